"""The detector outside PyTorch: ``charm3r export`` to ONNX, and onnxruntime in ``charm3r predict --onnx``.

The exported graph is :meth:`Detector.detect_dense`: inputs the network image ``(B, 3, H, W)``
(resized and normalised as :func:`charm3r.train.data.to_input_tensor` does), its intrinsics
``K (B, 3, 3)`` and the camera height ``cam_height (B,)`` in metres, so one file serves every platform;
outputs the top-k peaks of each image with their 3D boxes (:data:`DETECTION_KEYS`). The file carries
what ``predict`` needs beside the weights (input size, top-k, the training focal length, the class
mean sizes, the config) as ONNX metadata. onnxruntime is an optional dependency
(``pip install 'charm3r[onnx]'``); exporting needs ``onnx`` and ``onnxscript`` (same extra).
"""

from __future__ import annotations

import contextlib
import io
import json
import warnings
from pathlib import Path

import numpy as np
import torch

from .._io import atomic_write_bytes
from ..errors import Charm3rError, ConfigError
from ..model.detector import DETECTION_KEYS, split_detections

INPUTS = ("image", "K", "cam_height")
META_PREFIX = "charm3r."


class _Graph(torch.nn.Module):
    def __init__(self, model, topk: int):
        super().__init__()
        self.model, self.topk = model, topk

    def forward(self, image, K, cam_height):
        d = self.model.detect_dense(image, K, cam_height, topk=self.topk)
        return tuple(d[key] for key in DETECTION_KEYS)


def _need(module: str):
    try:
        return __import__(module)
    except ImportError:
        raise Charm3rError(f"{module} is not installed: pip install 'charm3r[onnx]' (onnx, onnxscript, "
                           "onnxruntime)") from None


def export_onnx(checkpoint, out, *, topk: int | None = None, opset: int = 18) -> Path:
    """Write ``checkpoint``'s detector as an ONNX graph to ``out`` (atomically); returns ``out``.

    ``topk``: peaks per image (default: the checkpoint's ``test.topk``). The batch size is free."""
    from ..train import load_checkpoint, model_from_checkpoint
    from .inference import training_focal_px, training_label_sizes

    ckpt = load_checkpoint(checkpoint)
    model, cfg = model_from_checkpoint(checkpoint, loaded=ckpt)
    return write_onnx(model, out, input_wh=cfg.data.input_wh, topk=cfg.test.topk if topk is None else topk,
                      opset=opset, meta={"score_threshold": cfg.test.score_threshold,
                                         "input_focal_px": training_focal_px(ckpt, cfg),
                                         "label_sizes_hwl": training_label_sizes(ckpt, cfg),
                                         "depth_mode": cfg.model.depth_mode, "checkpoint": Path(checkpoint).name,
                                         "config": cfg.to_yaml()})


def write_onnx(model, out, *, input_wh, topk: int, opset: int = 18, meta: dict | None = None) -> Path:
    """Write a :class:`Detector` (in eval mode) as the ONNX graph of :meth:`Detector.detect_dense`
    for ``input_wh`` images and ``topk`` peaks; ``meta`` is added to the file's metadata."""
    onnx = _need("onnx")
    _need("onnxscript")
    if int(topk) < 1:
        raise ConfigError(f"--topk must be >= 1, got {topk}")
    out, (w, h) = Path(out), input_wh
    fx = float((meta or {}).get("input_focal_px") or 0.5 * w)
    K = torch.tensor([[[fx, 0.0, w / 2], [0.0, fx, h / 2], [0.0, 0.0, 1.0]]] * 2)
    example = (torch.zeros(2, 3, h, w), K, torch.full((2,), 1.5))
    batch = torch.export.Dim("batch", min=1)
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):  # the exporter's chatter
        warnings.simplefilter("ignore")
        program = torch.onnx.export(_Graph(model.eval(), int(topk)), example, dynamo=True, opset_version=opset,
                                    input_names=list(INPUTS), output_names=list(DETECTION_KEYS),
                                    dynamic_shapes={"image": {0: batch}, "K": {0: batch}, "cam_height": {0: batch}},
                                    verbose=False)
    proto = program.model_proto
    for key, value in {"input_wh": [w, h], "topk": int(topk), "mean_sizes": model.mean_sizes.tolist(),
                       **(meta or {})}.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = META_PREFIX + key, json.dumps(value)
    onnx.checker.check_model(proto)
    atomic_write_bytes(out, proto.SerializeToString())
    return out


class OnnxDetector:
    """An exported detector run by onnxruntime, with :class:`Detector`'s ``eval()``, ``detect()`` and
    ``mean_sizes``, so that :func:`charm3r.engine.predict_samples` runs it as it runs the model."""

    def __init__(self, path, *, threads: int | None = None):
        ort = _need("onnxruntime")
        path = Path(path)
        if not path.is_file():
            raise Charm3rError(f"{path}: no such ONNX file")
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = threads
        # no busy-waiting between runs: the CPU goes back to whatever else runs (the caller's own work)
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise Charm3rError(f"{path}: not a loadable ONNX model ({exc})") from None
        props = self.session.get_modelmeta().custom_metadata_map
        meta = {k[len(META_PREFIX):]: json.loads(v) for k, v in props.items() if k.startswith(META_PREFIX)}
        missing = {"input_wh", "topk", "mean_sizes"} - set(meta)
        if missing:
            raise Charm3rError(f"{path}: not written by charm3r export (no {', '.join(sorted(missing))} metadata)")
        have = {o.name for o in self.session.get_outputs()}
        if set(DETECTION_KEYS) - have:
            raise Charm3rError(f"{path}: written by an older charm3r export (no "
                               f"{', '.join(k for k in DETECTION_KEYS if k not in have)} output); export it again")
        self.meta = meta
        self.input_wh = tuple(meta["input_wh"])
        self.topk = int(meta["topk"])
        self.mean_sizes = torch.tensor(meta["mean_sizes"])

    def eval(self) -> "OnnxDetector":
        return self

    def detect(self, images, K, cam_height_m, *, topk: int = 50, score_threshold: float = 0.0) -> list[dict]:
        """As :meth:`Detector.detect`; ``topk`` must be the exported one."""
        if topk != self.topk:
            raise ConfigError(f"this ONNX graph returns {self.topk} peaks an image, not {topk} (export with --topk)")
        feed = {"image": images.detach().cpu().float().numpy(), "K": K.detach().cpu().float().numpy(),
                "cam_height": cam_height_m.detach().cpu().float().numpy()}
        outs = self.session.run(list(DETECTION_KEYS), feed)
        return split_detections({key: torch.from_numpy(np.asarray(o)) for key, o in zip(DETECTION_KEYS, outs)},
                                score_threshold)
