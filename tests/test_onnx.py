"""``charm3r export`` and ``charm3r predict --onnx``: the ONNX graph run by onnxruntime against PyTorch."""

import numpy as np
import pytest
from test_inference import _predict_inputs, checkpoint  # noqa: F401 (the module's trained checkpoint fixture)

from charm3r.cli import main
from charm3r.data import MultiHeightDataset, read_label

pytest.importorskip("onnxruntime")
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def exported(checkpoint, tmp_path_factory):  # noqa: F811
    out = tmp_path_factory.mktemp("onnx") / "model.onnx"
    assert main(["export", str(checkpoint), "--out", str(out)]) == 0
    return out


def test_onnx_matches_pytorch_at_two_camera_heights_through_one_file(small_dataset, checkpoint, exported):  # noqa: F811
    import dataclasses

    from charm3r.engine import predict_samples
    from charm3r.engine.onnx import OnnxDetector
    from charm3r.train import model_from_checkpoint

    model, cfg = model_from_checkpoint(checkpoint)
    graph = OnnxDetector(exported)
    assert graph.input_wh == tuple(cfg.data.input_wh) and graph.topk == cfg.test.topk
    samples = list(MultiHeightDataset(small_dataset[0], split="val", dh_inches=0))
    depth_sums = []
    for H in (1.2, 2.3):
        frames = [dataclasses.replace(s, camera=s.camera.with_height(H)) for s in samples]
        kw = dict(input_wh=cfg.data.input_wh, topk=cfg.test.topk, score_threshold=0.0, batch_size=2)
        ours = [o for _, objs in predict_samples(model, frames, **kw) for o in objs]
        theirs = [o for _, objs in predict_samples(graph, frames, **kw) for o in objs]
        assert len(ours) == len(theirs) == cfg.test.topk * len(frames)
        loc = np.array([[o.location for o in ours], [o.location for o in theirs]])
        assert np.abs(loc[0] - loc[1]).max() <= 1e-3  # metres
        assert max(abs(a.score - b.score) for a, b in zip(ours, theirs)) <= 1e-4
        assert [a.cls for a in ours] == [b.cls for b in theirs]
        depth_sums.append(loc[0][:, 2].sum())
    assert abs(depth_sums[1] - depth_sums[0]) > 1.0  # the camera height is an input: the depths move with it


def test_predict_onnx_writes_the_same_objects(small_dataset, checkpoint, exported, tmp_path):  # noqa: F811
    images, calibs = _predict_inputs(small_dataset, tmp_path)
    for name, extra in (("torch", []), ("onnx", ["--onnx"])):
        model = exported if extra else checkpoint
        assert main(["predict", str(model), "--images", str(images), "--calib", str(calibs), "--out",
                     str(tmp_path / name), "--score-threshold", "0", "--quiet", *extra]) == 0
    for f in sorted((tmp_path / "torch" / "data").glob("*.txt")):
        a, b = read_label(f, with_score=True), read_label(tmp_path / "onnx" / "data" / f.name, with_score=True)
        assert len(a) == len(b) > 0
        np.testing.assert_allclose([o.location for o in a], [o.location for o in b], atol=2e-3)
        np.testing.assert_allclose([o.box2d for o in a], [o.box2d for o in b], atol=0.02)


def test_a_file_not_from_export_is_refused(tmp_path):
    from charm3r.engine.onnx import OnnxDetector
    from charm3r.errors import Charm3rError

    bad = tmp_path / "x.onnx"
    bad.write_bytes(b"not an onnx model")
    with pytest.raises(Charm3rError, match="x.onnx: not a loadable ONNX model"):
        OnnxDetector(bad)
    with pytest.raises(Charm3rError, match="no such ONNX file"):
        OnnxDetector(tmp_path / "missing.onnx")
