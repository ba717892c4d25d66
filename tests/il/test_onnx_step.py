"""The U-Net step on ONNX Runtime (vitas.il.onnx_step): same numbers as eager, fresh weights
seen, clear fallbacks and errors."""

from __future__ import annotations

import warnings

import pytest
import torch

from vitas.il import onnx_step
from vitas.il.policy import DiffusionPolicy, DiffusionPolicyConfig, PolicyShapes
from vitas.il.unet import ConditionalUnet1D

pytestmark = pytest.mark.skipif(not onnx_step.available(), reason="onnxruntime / onnx not installed")


def unet_and_inputs(b: int = 1, seed: int = 0):
    torch.manual_seed(seed)
    u = ConditionalUnet1D(action_dim=3, global_cond_dim=5, down_dims=(16, 32, 64)).eval()
    x, cond = torch.randn(b, 16, 3), torch.randn(b, 5)
    with torch.no_grad():
        packed = u.precompute_packed_films(torch.tensor([90, 40]), cond)  # two steps' FiLMs
    return u, x, packed, cond


@pytest.mark.parametrize("b", [1, 4])
def test_the_onnx_step_equals_the_eager_step(b):
    u, x, packed, cond = unet_and_inputs(b)
    step = onnx_step.onnx_step(u, x, packed[0])
    assert step is not None
    with torch.no_grad():
        for i, t in enumerate((90, 40)):  # one graph for every denoising step: the FiLMs are inputs
            want = u(x, torch.tensor([t]).expand(b), cond)  # conditioned step by step
            got = step(x, packed[i])
            assert got.shape == want.shape == (b, 16, 3)
            torch.testing.assert_close(got, want, atol=1e-5, rtol=0)
            assert (want - u(x, 0, films=u.unpack_films(packed[1 - i]))).abs().max() > 1e-3  # the films matter


def test_the_session_is_cached_and_a_weight_update_exports_again():
    u, x, packed, _ = unet_and_inputs()
    s1 = onnx_step.onnx_step(u, x, packed[0])
    assert onnx_step.onnx_step(u, x, packed[0]) is s1  # same shape and weights: cached
    with torch.no_grad():
        before = s1(x, packed[0])
        for p in u.parameters():
            p.mul_(1.1)  # in place, same storage (an optimizer step)
        want = u(x, 0, films=u.unpack_films(packed[0]))
    s2 = onnx_step.onnx_step(u, x, packed[0])
    assert s2 is not s1  # the version counters changed: the old graph holds stale weights
    torch.testing.assert_close(s2(x, packed[0]), want, atol=1e-5, rtol=0)
    assert (before - want).abs().max() > 1e-3
    assert onnx_step.onnx_step(u, torch.randn(2, 16, 3), packed[0].expand(2, -1)) is not s2  # new batch size


def test_no_session_for_float64_and_a_failed_export_falls_back_with_a_warning(monkeypatch):
    u, x, packed, _ = unet_and_inputs()
    assert onnx_step.onnx_step(u.double(), x.double(), packed[0].double()) is None
    u, x, packed, _ = unet_and_inputs(seed=1)

    def broken(*a, **k):
        raise RuntimeError("no exporter here")

    monkeypatch.setattr(torch.onnx, "export", broken)
    with pytest.warns(RuntimeWarning, match="ONNX export of the U-Net step failed.*no exporter here"):
        assert onnx_step.onnx_step(u, x, packed[0]) is None


SHAPES = PolicyShapes(action_dim=3, image_size=16, tactile=(2, 8, 8), tactile_channels=1, proprio_dim=4)


def small_policy() -> DiffusionPolicy:
    torch.manual_seed(0)
    cfg = DiffusionPolicyConfig(method="dp-cnn", method_options={"feature_dim": 8, "cameras": "rgb"},
                                down_dims=(16, 32), horizon=8, n_action_steps=4)
    return DiffusionPolicy(cfg, SHAPES).eval()


def obs_batch():
    g = torch.Generator().manual_seed(0)
    return {"rgb": torch.randint(0, 256, (1, 2, 16, 16, 3), dtype=torch.uint8, generator=g),
            "proprio": torch.randn(1, 2, 4, generator=g)}


def test_the_policy_picks_onnx_on_auto_and_validates_the_runtime(monkeypatch):
    p = small_policy()
    used = []
    real = onnx_step.onnx_step
    monkeypatch.setattr(onnx_step, "onnx_step", lambda *a: used.append(1) or real(*a))
    a = p.predict_action(obs_batch(), generator=torch.Generator().manual_seed(1))
    assert used  # "auto" on a CPU with ONNX Runtime
    b = p.predict_action(obs_batch(), generator=torch.Generator().manual_seed(1), runtime="eager")
    torch.testing.assert_close(a, b, atol=1e-4, rtol=0)
    with pytest.raises(ValueError, match="sampler runtime 'tensorrt' is invalid"):
        p.predict_action(obs_batch(), runtime="tensorrt")
    monkeypatch.setattr(onnx_step, "available", lambda: False)
    with pytest.raises(ValueError, match="'onnx' needs a CPU policy and onnxruntime"):
        p.predict_action(obs_batch(), runtime="onnx")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # auto without ONNX Runtime: the trace, silently
        c = p.predict_action(obs_batch(), generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(c, b, atol=1e-4, rtol=0)
