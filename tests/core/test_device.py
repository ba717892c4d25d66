"""Device and precision selection (vitas.device)."""

import pytest
import torch

from vitas import device as D


def test_pick_device_cpu_and_errors():
    assert D.pick_device("cpu") == torch.device("cpu")
    assert D.pick_device(" CPU ") == torch.device("cpu")
    with pytest.raises(ValueError, match="not a device name|not supported"):
        D.pick_device("tpu")
    if not torch.cuda.is_available():
        assert D.pick_device("auto").type in ("cpu", "mps")
        with pytest.raises(ValueError, match="CUDA is not available"):
            D.pick_device("cuda")


def test_pick_precision_rules(monkeypatch):
    cpu = torch.device("cpu")
    assert D.pick_precision("fp32", cpu) is None
    assert D.pick_precision("bf16", cpu) is torch.bfloat16  # explicit: allowed on any CPU
    monkeypatch.setattr(D, "cpu_has_native_bf16", lambda: True)
    assert D.pick_precision("auto", cpu) is torch.bfloat16
    monkeypatch.setattr(D, "cpu_has_native_bf16", lambda: False)
    assert D.pick_precision("auto", cpu) is None  # emulated bf16 is slower: stay float32
    with pytest.raises(ValueError, match="precision='fp16' is invalid"):
        D.pick_precision("fp16", cpu)
    with pytest.raises(ValueError, match="not supported on device mps"):
        D.pick_precision("bf16", torch.device("mps"))
    assert D.pick_precision("auto", torch.device("mps")) is None


def test_cpu_bf16_probe_is_a_bool():
    assert isinstance(D.cpu_has_native_bf16(), bool)


def test_fused_optimizer_is_used_on_cpu_and_cuda_only():
    from vitas.device import fused_optimizer

    assert fused_optimizer(torch.device("cpu")) is True
    assert fused_optimizer(torch.device("cuda", 0)) is True
    assert fused_optimizer(torch.device("mps")) is None  # torch's default implementation
    opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(2))], fused=fused_optimizer(torch.device("cpu")))
    assert opt.defaults["fused"] is True
