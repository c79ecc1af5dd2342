"""The camera height of a new platform, estimated from the detector's own 2D boxes (issue 16).

CHARM3R's ground branch needs the camera height; a robot whose mount is not yet calibrated does not
know it. The 2D boxes, the classes, headings and 3D sizes of the detections do not depend on the
height the model is given (only the ground branch and the fused depth do), so one pass with any
provisional height gives them, :mod:`charm3r.geometry.height` turns them into a height (and
horizon), and a second pass detects with it.

Per detection (:func:`ground_objects`) one of four readings:

- ``class`` (the default): the 2D box's bottom and top edges with the class's mean size (that of the
  model's training labels, :func:`charm3r.engine.training_label_sizes`) and the predicted heading,
  corrected for the 3D box's depth extent (:func:`charm3r.geometry.box_camera_heights`); the fit
  averages the heights the boxes imply to the class means, so the objects' scatter about them
  cancels (:func:`charm3r.geometry.fit_box_camera_height`);
- ``segment``: the 2D box's bottom edge and height with the class's mean 3D height, as a vertical
  segment (single-view metrology as Hoiem et al. wrote it: biased where the camera sees the roofs);
- ``predicted``: the model's own bottom centre, vertical axis and 3D height;
- ``box``: as ``class`` with the model's predicted size instead of the class mean (its predicted 3D
  heights drift with the camera height, so this reading does too).

The box readings leave out boxes cut by the image border.

Detections count when their 2D confidence (``score2d``, the heatmap score) reaches ``min_score``:
the 3D score also holds the depth's uncertainty, which says nothing of the box. The horizon is the
level camera's (the principal point's row) unless ``fit_horizon``: then a fit over a whole folder
(``pooled``: one camera, one mount) places it too, hence the pitch, but with class sizes far less
surely than the height (:mod:`charm3r.geometry.height`). Where too few objects are found the fit
falls back: from the horizon fit to the level one, then to ``fallback_m``, and says so.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..data import Sample
from ..errors import Charm3rError
from ..geometry import HeightEstimate, fit_box_camera_height, fit_camera_height, footprint_half_depth
from ..model import CLASS_NAMES
from .inference import predict_samples

PRIORS = ("class", "segment", "predicted", "box")
SIZED_PRIORS = ("class", "segment")  # the readings that take the class sizes (``sizes_hwl``)
MIN_SCORE = 0.3  # the 2D confidence of the detections behind a height estimate
BORDER_PX = 2.0  # a box this close to the image's edge may be cut by it


def ground_objects(model, samples, *, min_score: float = MIN_SCORE, sizes_hwl: dict | None = None,
                   **predict_kw) -> list[dict]:
    """Per sample, the arrays of each reading (module docstring) of its detections whose ``score2d``
    is at least ``min_score``, rows relative to the principal point in original pixels:

    - ``segment``, ``predicted``: ``(v_bottom, h2d, h3d)`` of the line ``v_bottom = v_h + H h2d /
      h3d``; ``predicted`` takes the model's bottom centre ``v_b`` (its ground branch's pixel) and the
      image height of the object's vertical axis ``2 (v_b - v_c)`` (``v_c`` the projected 3D centre:
      the centre stands above the bottom centre at the same depth);
    - ``class``, ``box``: ``(v_bottom, v_top, h3d, half_depth_m)`` of
      :func:`charm3r.geometry.fit_box_camera_height`.

    ``sizes_hwl``: per class name the mean ``[h, w, l]`` of the training labels
    (:func:`charm3r.engine.training_label_sizes`); default the detector's anchor sizes
    (``model.mean_sizes``), which need not be the data's. ``predict_kw`` goes to
    :func:`predict_samples`; its ``score_threshold`` (on the 3D score) defaults to ``min(min_score,
    0.05)``, so that no detection confident enough in 2D is dropped before ``min_score`` is applied."""
    from ..data.augment import scale_shift_affine

    predict_kw.setdefault("score_threshold", min(min_score, 0.05))

    sizes = {name: np.asarray(model.mean_sizes[i].tolist(), np.float64) for i, name in enumerate(CLASS_NAMES)}
    sizes.update({name: np.asarray(v, np.float64) for name, v in (sizes_hwl or {}).items()})
    out = []
    for s, objects, det in predict_samples(model, samples, extras=True, **predict_kw):
        h, w = s.image.shape[:2]
        A = scale_shift_affine((w, h), predict_kw["input_wh"])
        keep = (det["score2d"] >= min_score).numpy()
        objs = [o for o, k in zip(objects, keep) if k]
        box = np.array([o.box2d for o in objs]).reshape(-1, 4)
        ry = [o.rotation_y for o in objs]
        v_b = (det["v_b"].double().numpy()[keep] - A[1, 2]) / A[1, 1]
        v_c = (det["uv_c"][:, 1].double().numpy()[keep] - A[1, 2]) / A[1, 1]
        dims = det["dims_hwl"].double().numpy()[keep].reshape(-1, 3)
        prior = np.array([sizes[o.cls] for o in objs]).reshape(-1, 3)
        inside = ((box[:, 0] > BORDER_PX) & (box[:, 1] > BORDER_PX) & (box[:, 2] < w - 1 - BORDER_PX)
                  & (box[:, 3] < h - 1 - BORDER_PX))
        bottom, top = box[:, 3] - s.camera.K[1, 2], box[:, 1] - s.camera.K[1, 2]

        def boxes(d):
            return bottom[inside], top[inside], d[inside, 0], footprint_half_depth(d, ry)[inside]

        out.append({"class": boxes(prior), "segment": (bottom, bottom - top, prior[:, 0]),
                    "predicted": (v_b - s.camera.K[1, 2], 2 * (v_b - v_c), dims[:, 0]), "box": boxes(dims)})
    return out


def _check_priors(priors: tuple[str, ...]) -> None:
    if not priors or any(p not in PRIORS for p in priors):
        raise ValueError(f"prior must be one or more of {PRIORS}, got {', '.join(map(repr, priors)) or 'none'}")


def _fit(prior: str, reading, fy: float, fallback_m: float, fit_horizon: bool) -> HeightEstimate:
    """The horizon fit (with ``fit_horizon``), else the level camera's, else the fallback (rows
    relative to ``cy``)."""
    def fit(horizon=None):
        if prior in ("class", "box"):
            return fit_box_camera_height(*reading, fy, horizon=horizon)
        return fit_camera_height(*reading, horizon=horizon)

    est = fit() if fit_horizon else fit(horizon=0.0)
    if est.fallback and fit_horizon:
        est = fit(horizon=0.0)
    if est.fallback:
        est = dataclasses.replace(est, height_m=fallback_m, horizon_v=0.0)
    return est


def fit_heights(objects: list[dict], samples: Sequence[Sample], *, pooled: bool = True, prior: str = "class",
                fallback_m: float, fit_horizon: bool = False) -> list[HeightEstimate]:
    """One height estimate per sample from :func:`ground_objects`' arrays (the same one for all when
    ``pooled``); ``horizon_v`` is in each sample's own image rows. ``fit_horizon``: fit the horizon
    (hence the pitch) too, else take the level camera's."""
    _check_priors((prior,))
    if pooled:  # one camera: the first frame's focal length is every frame's
        cat = [np.concatenate(arrays) for arrays in zip(*(p[prior] for p in objects))]
        ests = [_fit(prior, cat, float(samples[0].camera.K[1, 1]), fallback_m, fit_horizon)] * len(objects) \
            if objects else []
    else:
        ests = [_fit(prior, p[prior], float(s.camera.K[1, 1]), fallback_m, fit_horizon)
                for p, s in zip(objects, samples)]
    return [dataclasses.replace(e, horizon_v=e.horizon_v + float(s.camera.K[1, 2])) for e, s in zip(ests, samples)]


def estimate_camera_heights(model, samples: Sequence[Sample], *, pooled: bool = True, prior: str = "class",
                            min_score: float = MIN_SCORE, fallback_m: float, fit_horizon: bool = False,
                            sizes_hwl: dict | None = None, **predict_kw) -> list[HeightEstimate]:
    """:func:`ground_objects` then :func:`fit_heights`: one height estimate per sample."""
    _check_priors((prior,))
    samples = list(samples)
    return fit_heights(ground_objects(model, samples, min_score=min_score, sizes_hwl=sizes_hwl, **predict_kw),
                       samples, pooled=pooled, prior=prior, fallback_m=fallback_m, fit_horizon=fit_horizon)


@dataclasses.dataclass(frozen=True)
class HeightCalibration:
    """A detector's folder estimates (:func:`estimate_camera_heights`, ``pooled``) made at known
    camera heights, and the map back from an estimate to the height it was made at.

    Away from its training height a detector's 2D boxes drift as its depth does, and the estimate
    with them, toward the training height. Measured on rendered frames at a few heights (not those
    of the validation split: :func:`calibrate_height_estimator`), the drift is undone by the
    piecewise-linear map through the points ``(estimated_m[i], true_m[i])``, continued past the ends
    along the end segments.

    >>> cal = HeightCalibration(estimated_m=(0.90, 1.49, 2.13), true_m=(0.83, 1.51, 2.27))
    >>> round(cal(0.90), 6), round(cal(1.195), 6), round(cal(2.13), 6)
    (0.83, 1.17, 2.27)
    >>> round(cal(2.45), 4)  # beyond the last point: the last segment's slope
    2.65
    """

    estimated_m: tuple[float, ...]
    true_m: tuple[float, ...]

    def __post_init__(self):
        est, true = np.asarray(self.estimated_m, np.float64), np.asarray(self.true_m, np.float64)
        if est.shape != true.shape or est.ndim != 1 or len(est) < 2:
            raise Charm3rError(f"a height calibration needs >= 2 (estimated, true) pairs of equal length, "
                               f"got {len(est)} and {len(true)}")
        if not (np.isfinite(est).all() and np.isfinite(true).all() and (est > 0).all() and (true > 0).all()):
            raise Charm3rError(f"a height calibration's heights must be > 0 m and finite, got {est} and {true}")
        if not ((np.diff(est) > 0).all() and (np.diff(true) > 0).all()):
            raise Charm3rError(f"a height calibration must rise in both the estimates and the true heights (a "
                               f"higher camera estimated higher), got estimates {est} at {true}")
        object.__setattr__(self, "estimated_m", tuple(map(float, est)))
        object.__setattr__(self, "true_m", tuple(map(float, true)))

    def _segment(self, estimate_m: float) -> tuple[int, float]:
        """The segment the estimate falls in (the end ones beyond the points) and its d(true)/d(estimate)."""
        est, true = self.estimated_m, self.true_m
        i = int(np.clip(np.searchsorted(est, estimate_m) - 1, 0, len(est) - 2))
        return i, (true[i + 1] - true[i]) / (est[i + 1] - est[i])

    def slope(self, estimate_m: float) -> float:
        """d(true)/d(estimate) of the segment the estimate falls in."""
        return float(self._segment(estimate_m)[1])

    def __call__(self, estimate_m: float) -> float:
        i, slope = self._segment(estimate_m)
        return float(self.true_m[i] + slope * (estimate_m - self.estimated_m[i]))

    def apply(self, estimates: Sequence[HeightEstimate]) -> list[HeightEstimate]:
        """The estimates mapped back, with their standard errors scaled by the local slope; a
        fallback keeps its default height."""
        return [e if e.fallback else dataclasses.replace(e, height_m=self(e.height_m),
                                                            height_se_m=e.height_se_m * self.slope(e.height_m))
                for e in estimates]

    def to_dict(self) -> dict:
        return {"estimated_m": list(self.estimated_m), "true_m": list(self.true_m)}

    @classmethod
    def load(cls, path, *, expect: dict | None = None) -> "HeightCalibration":
        """From the JSON file :func:`calibrate_height_estimator`'s caller wrote (``to_dict`` plus any
        other keys, kept for people). ``expect``: settings the estimate to be mapped was made with
        (e.g. ``{"prior": "class", "min_score": 0.3}``); where the file records one of them
        differently, its points do not apply, and that is an error."""
        try:
            doc = json.loads(Path(path).read_text())
            cal = cls(estimated_m=tuple(doc["estimated_m"]), true_m=tuple(doc["true_m"]))
        except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise Charm3rError(f"{path}: not a height calibration ({type(e).__name__}: {e})") from None
        for key, mine in (expect or {}).items():
            if key in doc and doc[key] != mine:
                raise Charm3rError(f"{path} was made with {key} {doc[key]!r}, and this estimate with {mine!r}: "
                                   "make the calibration again with the same settings")
        return cal


def calibrate_height_estimators(model, folders: Sequence[Sequence[Sample]], *, priors: Sequence[str] = ("class",),
                                min_score: float = MIN_SCORE, sizes_hwl: dict | None = None,
                                **predict_kw) -> dict[str, HeightCalibration]:
    """Per reading in ``priors``, the folder estimate of each folder of frames (one camera height
    each, known from its calibs) against that height, from one pass of the model per folder. Use
    frames the estimate will not be judged on (a training split)."""
    priors = tuple(priors)
    _check_priors(priors)
    est, true = {p: [] for p in priors}, []
    for samples in folders:
        samples = list(samples)
        heights = {round(s.cam_height_m, 6) for s in samples}
        if len(heights) != 1:
            raise Charm3rError(f"a calibration folder needs one camera height, got {sorted(heights)}")
        height_m = samples[0].cam_height_m
        objects = ground_objects(model, samples, min_score=min_score, sizes_hwl=sizes_hwl, **predict_kw)
        for p in priors:
            e = fit_heights(objects, samples, pooled=True, prior=p, fallback_m=height_m)[0]
            if e.fallback:
                raise Charm3rError(f"no {p} height estimate at {height_m:.3f} m to calibrate with: {e.reason}")
            est[p].append(e.height_m)
        true.append(height_m)
    order = np.argsort(true)
    return {p: HeightCalibration(estimated_m=tuple(np.asarray(est[p])[order]), true_m=tuple(np.asarray(true)[order]))
            for p in priors}


def calibrate_height_estimator(model, folders: Sequence[Sequence[Sample]], *, prior: str = "class",
                               **kw) -> HeightCalibration:
    """:func:`calibrate_height_estimators` for one reading."""
    return calibrate_height_estimators(model, folders, priors=(prior,), **kw)[prior]


def with_heights(samples: Sequence[Sample], heights_m) -> list[Sample]:
    """The samples with their cameras at the given heights."""
    return [dataclasses.replace(s, camera=s.camera.with_height(float(h))) for s, h in zip(samples, heights_m)]
