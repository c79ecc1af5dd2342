"""The camera height of a new platform, estimated from the detector's own 2D boxes (issue 16).

CHARM3R's ground branch needs the camera height; a robot whose mount is not yet calibrated does not
know it. The 2D boxes, the classes and the 3D heights of the detections do not depend on the height
the model is given (only the ground branch and the fused depth do), so one pass with any provisional
height gives them, :func:`charm3r.geometry.fit_camera_height` turns them into a height (and horizon),
and a second pass detects with it (:func:`predict_with_estimated_height`).

Per detection (:func:`ground_objects`) either the 2D box's bottom edge and height with the class's
mean 3D height (``prior="class"``: single-view metrology as Hoiem et al. wrote it) or the model's
own bottom centre, vertical axis and 3D height (``prior="predicted"``). A fit over a whole folder (``pooled``: one camera, one mount) fits the
horizon too, hence the pitch; one image's few objects fit the height with the level camera's horizon
(the principal point's row). Where too few objects are found the fit falls back: from the horizon fit
to the level one, then to ``fallback_m``, and says so.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from ..data import Sample
from ..geometry import HeightEstimate, fit_camera_height
from ..model import CLASS_NAMES
from .inference import predict_samples

PRIORS = ("class", "predicted")
MIN_SCORE = 0.3  # detections behind a height estimate


def ground_objects(model, samples, *, min_score: float = MIN_SCORE, **predict_kw) -> list[dict]:
    """Per sample, its confident detections as arrays of the two ways to read an object's line
    ``v_bottom = v_h + H h2d / h3d`` (rows relative to the principal point, original pixels):

    - ``class``: the 2D box's bottom edge and height, and the class's mean 3D height;
    - ``predicted``: the model's bottom centre ``v_b`` (its ground branch's pixel), the image
      height of the object's vertical axis ``2 (v_b - v_c)`` (``v_c`` the projected 3D centre: the
      centre stands above the bottom centre at the same depth) and the predicted 3D height.

    ``predict_kw`` goes to :func:`predict_samples`."""
    from ..data.augment import scale_shift_affine

    class_h = {name: float(model.mean_sizes[i, 0]) for i, name in enumerate(CLASS_NAMES)}
    out = []
    for s, objects, det in predict_samples(model, samples, extras=True, **predict_kw):
        h, w = s.image.shape[:2]
        A = scale_shift_affine((w, h), predict_kw["input_wh"])
        keep = (det["score"] >= min_score).numpy()
        objs = [o for o, k in zip(objects, keep) if k]
        box = np.array([o.box2d for o in objs]).reshape(-1, 4)
        v_b = (det["v_b"].double().numpy()[keep] - A[1, 2]) / A[1, 1]
        v_c = (det["uv_c"][:, 1].double().numpy()[keep] - A[1, 2]) / A[1, 1]
        cy = s.camera.K[1, 2]
        out.append({"class": (box[:, 3] - cy, box[:, 3] - box[:, 1], np.array([class_h[o.cls] for o in objs])),
                    "predicted": (v_b - cy, 2 * (v_b - v_c), det["dims_hwl"][:, 0].double().numpy()[keep])})
    return out


def _fit(y, h2d, h3d, fallback_m: float) -> HeightEstimate:
    """The horizon fit, else the level camera's, else the fallback (rows relative to ``cy``)."""
    est = fit_camera_height(y, h2d, h3d)
    if est.fallback:
        est = fit_camera_height(y, h2d, h3d, horizon=0.0)
    if est.fallback:
        est = dataclasses.replace(est, height_m=fallback_m, horizon_v=0.0)
    return est


def fit_heights(objects: list[dict], samples: Sequence[Sample], *, pooled: bool = True, prior: str = "class",
                fallback_m: float) -> list[HeightEstimate]:
    """One height estimate per sample from :func:`ground_objects`' arrays (the same one for all when
    ``pooled``); ``horizon_v`` is in each sample's own image rows."""
    if prior not in PRIORS:
        raise ValueError(f"prior must be one of {PRIORS}, got {prior!r}")
    if pooled:
        cat = [np.concatenate([p[prior][k] for p in objects]) if objects else np.zeros(0) for k in range(3)]
        ests = [_fit(*cat, fallback_m)] * len(objects)
    else:
        ests = [_fit(*p[prior], fallback_m) for p in objects]
    return [dataclasses.replace(e, horizon_v=e.horizon_v + float(s.camera.K[1, 2])) for e, s in zip(ests, samples)]


def estimate_camera_heights(model, samples: Sequence[Sample], *, pooled: bool = True, prior: str = "class",
                            min_score: float = MIN_SCORE, fallback_m: float, **predict_kw) -> list[HeightEstimate]:
    """:func:`ground_objects` then :func:`fit_heights`: one height estimate per sample."""
    if prior not in PRIORS:
        raise ValueError(f"prior must be one of {PRIORS}, got {prior!r}")
    samples = list(samples)
    return fit_heights(ground_objects(model, samples, min_score=min_score, **predict_kw), samples, pooled=pooled,
                       prior=prior, fallback_m=fallback_m)


def with_heights(samples: Sequence[Sample], heights_m) -> list[Sample]:
    """The samples with their cameras at the given heights."""
    return [dataclasses.replace(s, camera=s.camera.with_height(float(h))) for s, h in zip(samples, heights_m)]
