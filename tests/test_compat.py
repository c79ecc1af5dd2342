"""A checkpoint saved by an earlier version loads and predicts what it predicted then.

``tests/data/compat/model.pt`` is a small CHARM3R (timm's ``test_efficientnet``, 20 epochs on the
``small_dataset`` frames) saved before the code was reorganised (issue 15), with its predictions on
the ``small_dataset`` val frames at dH = 0 and +30 in ``predictions.json``. The tolerances are float32
round-off of the same arithmetic, reordered: 1e-3 px, 1e-4 m, 1e-5 rad, relative 1e-4 on scores.
"""

import json
from pathlib import Path

import numpy as np

from charm3r.data import MultiHeightDataset
from charm3r.engine import predict_samples
from charm3r.train.loop import model_from_checkpoint

COMPAT = Path(__file__).parent / "data" / "compat"


def test_an_old_checkpoint_predicts_what_it_did(small_dataset):
    expected = json.loads((COMPAT / "predictions.json").read_text())
    model, cfg = model_from_checkpoint(COMPAT / "model.pt")
    got = []
    for dh in (0, 30):
        ds = MultiHeightDataset(small_dataset[0], split="val", dh_inches=dh)
        for s, objs in predict_samples(model, ds, input_wh=cfg.data.input_wh, topk=10, score_threshold=0.0):
            got += [(dh, s.frame_id, o) for o in objs]
    assert len(got) == len(expected) == 40
    for (dh, fid, o), e in zip(got, expected):
        assert (dh, fid, o.cls) == (e["dh"], e["frame"], e["cls"])
        np.testing.assert_allclose(o.score, e["score"], rtol=1e-4)
        np.testing.assert_allclose(o.box2d, e["box2d"], atol=1e-3)
        np.testing.assert_allclose(o.location, e["location"], atol=1e-4)
        np.testing.assert_allclose(o.dims_hwl, e["dims_hwl"], atol=1e-4)
        np.testing.assert_allclose([o.alpha, o.rotation_y], [e["alpha"], e["rotation_y"]], atol=1e-5)
