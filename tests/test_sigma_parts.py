"""scripts/sigma_parts.py: the fused depth's standard deviation split into its branches' recovers the
heads' own log-variances."""
import importlib.util
import sys
from pathlib import Path

import torch

from charm3r.model import Detector, DetectorConfig

_SCRIPTS = Path(__file__).parents[1] / "scripts"
sys.path.insert(0, str(_SCRIPTS))  # sigma_parts imports peaks, as it does when run as a script
_SPEC = importlib.util.spec_from_file_location("sigma_parts", _SCRIPTS / "sigma_parts.py")
sigma_parts = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(sigma_parts)
sys.path.remove(str(_SCRIPTS))


def test_the_split_recovers_the_heads_log_variances(K_cpu):
    torch.manual_seed(0)
    m = Detector(config=DetectorConfig(depth_mode="charm3r", neck_channels=16)).eval()
    with torch.no_grad():
        m.roi.out.bias.uniform_(-1.0, 1.0)
    heads = []
    m.roi.register_forward_hook(lambda mod, args, out: heads.append(out))
    store, peaks = [], []
    sigma_parts._capture(m, store, peaks)
    try:
        K = torch.tensor(K_cpu, dtype=torch.float32)[None].repeat(2, 1, 1)
        m.detect_dense(torch.rand(2, 3, 96, 224), K, torch.tensor([0.9, 2.2]), topk=5)
    finally:
        sigma_parts.detector_module.decode_peaks = sigma_parts.decode_peaks_unwrapped
    (sig,), (head,) = store, heads
    assert sig.shape == (10, len(sigma_parts.COLUMNS) - 1) and peaks[0].shape == (10, 2)
    sigma, sigma_reg, sigma_geo, sigma_res, sigma_ground = sig.T
    # sigma_res comes back through expm1 of a difference of log-variances: float32 rounding, 1e-4
    torch.testing.assert_close(sigma_res, torch.exp(0.5 * head["depth_logvar"][:, 0]), rtol=1e-4, atol=0)
    torch.testing.assert_close(sigma_ground, torch.exp(0.5 * head["alpha_logvar"][:, 0]), rtol=1e-6, atol=0)
    # the average's variance is a quarter of the branches' sum, the regressed branch's the sum of its parts'
    torch.testing.assert_close(sigma ** 2, (sigma_reg ** 2 + sigma_ground ** 2) / 4, rtol=1e-5, atol=0)
    torch.testing.assert_close(sigma_reg ** 2, sigma_geo ** 2 + sigma_res ** 2, rtol=1e-5, atol=0)
