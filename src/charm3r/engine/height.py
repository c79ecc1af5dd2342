"""The camera height of a new platform, estimated from the detector's own 2D boxes (issue 16).

CHARM3R's ground branch needs the camera height; a robot whose mount is not yet calibrated does not
know it. The 2D boxes, the classes and the 3D heights of the detections do not depend on the height
the model is given (only the ground branch and the fused depth do), so one pass with any provisional
height gives them, :func:`charm3r.geometry.fit_camera_height` turns them into a height (and horizon),
and a second pass detects with it (:func:`predict_with_estimated_height`).

Per detection the ground contact is the 2D box's bottom edge, ``h2d`` its height, and ``h3d`` either
the class's mean height (``prior="class"``) or the detection's predicted 3D height
(``prior="predicted"``). A fit over a whole folder (``pooled``: one camera, one mount) fits the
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
    """Per sample, its confident detections as arrays: ``y`` the rows of the box bottoms relative
    to the principal point, ``h2d`` the box heights, ``h3d_class`` the class mean heights and
    ``h3d_predicted`` the predicted ones. ``predict_kw`` goes to :func:`predict_samples`."""
    class_h = {name: float(model.mean_sizes[i, 0]) for i, name in enumerate(CLASS_NAMES)}
    out = []
    for s, objects in predict_samples(model, samples, **predict_kw):
        objs = [o for o in objects if o.score >= min_score]
        box = np.array([o.box2d for o in objs]).reshape(-1, 4)
        out.append({"y": box[:, 3] - s.camera.K[1, 2], "h2d": box[:, 3] - box[:, 1],
                    "h3d_class": np.array([class_h[o.cls] for o in objs]),
                    "h3d_predicted": np.array([o.dims_hwl[0] for o in objs])})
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
    key = "h3d_" + prior
    if pooled:
        cat = {k: np.concatenate([p[k] for p in objects]) if objects else np.zeros(0) for k in ("y", "h2d", key)}
        ests = [_fit(cat["y"], cat["h2d"], cat[key], fallback_m)] * len(objects)
    else:
        ests = [_fit(p["y"], p["h2d"], p[key], fallback_m) for p in objects]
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
