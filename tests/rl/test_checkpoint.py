"""Atomic safetensors+JSON checkpoints: round trips, corruption and mismatch errors."""

import json
import random

import numpy as np
import pytest
import torch

from vitas.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    load_module_state,
    load_optimizer_state,
    optimizer_state,
    prefixed,
    prune_checkpoints,
    restore_rng_state,
    rng_state,
    save_checkpoint,
    unprefixed,
)


def _save(tmp_path, step=5, **meta):
    t = {"a": torch.arange(6.0).reshape(2, 3), "b/c": torch.tensor([1, 2], dtype=torch.int64)}
    return t, save_checkpoint(tmp_path / f"step_{step:010d}", t, {"x": 1, **meta}, kind="test")


def test_round_trip_and_no_temp_files(tmp_path):
    t, js = _save(tmp_path, note="hi")
    tensors, meta = load_checkpoint(js, kind="test")
    assert meta == {"x": 1, "note": "hi"}
    assert set(tensors) == {"a", "b/c"}
    assert torch.equal(tensors["a"], t["a"]) and tensors["b/c"].dtype == torch.int64
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "step_0000000005.json",
        "step_0000000005.safetensors",
    ]
    record = json.loads(js.read_text())
    assert record["format"] == "vitas-checkpoint" and record["tensors"]["a"] == ["float32", [2, 3]]


def test_corrupt_tensor_file_is_a_clear_error(tmp_path):
    _, js = _save(tmp_path)
    st = js.with_suffix(".safetensors")
    data = bytearray(st.read_bytes())
    data[-3] ^= 0xFF
    st.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(js)


def test_truncated_json_missing_file_and_wrong_kind(tmp_path):
    _, js = _save(tmp_path)
    with pytest.raises(CheckpointError, match="expected a 'ppo' checkpoint"):
        load_checkpoint(js, kind="ppo")
    js.with_suffix(".safetensors").unlink()
    with pytest.raises(CheckpointError, match="missing"):
        load_checkpoint(js)
    js.write_text(js.read_text()[:40])
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_checkpoint(js)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "step_0000000099")


def test_latest_skips_unfinished_and_prune_keeps_newest(tmp_path):
    for s in (0, 10, 20, 30):
        _save(tmp_path, step=s)
    # a tensor file whose JSON (commit record) was never written is not a checkpoint
    (tmp_path / "step_0000000040.safetensors").write_bytes(b"partial")
    assert latest_checkpoint(tmp_path).name == "step_0000000030"
    prune_checkpoints(tmp_path, keep=2, protect=(tmp_path / "step_0000000000",))
    assert [p.name for p in list_checkpoints(tmp_path)] == [
        "step_0000000000",
        "step_0000000020",
        "step_0000000030",
    ]


def _adam_steps(opt: torch.optim.Optimizer, net: torch.nn.Module, x: torch.Tensor, n: int) -> None:
    """``n`` Adam steps on the loss sum(net(x)^2)."""
    for _ in range(n):
        opt.zero_grad()
        net(x).pow(2).sum().backward()
        opt.step()


def test_optimizer_and_module_round_trip_continue_identically(tmp_path):
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    x = torch.randn(8, 3)
    _adam_steps(opt, net, x, 3)
    ot, ojs = optimizer_state(opt)
    js = save_checkpoint(
        tmp_path / "step_1",
        {**prefixed("net", net.state_dict()), **ot},
        {"optimizer": ojs},
        kind="test",
    )
    tensors, meta = load_checkpoint(js)
    net2 = torch.nn.Linear(3, 2)
    opt2 = torch.optim.Adam(net2.parameters(), lr=1e-2)
    load_module_state(net2, unprefixed("net", tensors), "net")
    load_optimizer_state(opt2, tensors, meta["optimizer"])
    for n, o in ((net, opt), (net2, opt2)):
        _adam_steps(o, n, x, 1)
    assert torch.equal(net.weight, net2.weight) and torch.equal(net.bias, net2.bias)


@pytest.mark.parametrize("saved_fused,own_fused", [(True, None), (None, True)])
def test_optimizer_implementation_flag_is_the_resuming_optimizers(saved_fused, own_fused):
    # fused Adam (the trainer's default on CPU / CUDA) and the per-tensor loop are the same rule:
    # a checkpoint of one resumes into the other, keeps the resuming optimizer's implementation
    # and continues with the same parameters.
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2, fused=saved_fused)
    x = torch.randn(8, 3)
    _adam_steps(opt, net, x, 3)
    ot, ojs = optimizer_state(opt)
    ot = {k: v.clone() for k, v in ot.items()}  # as if read from a file: no shared moments
    assert ojs["param_groups"][0]["fused"] is saved_fused
    net2 = torch.nn.Linear(3, 2)
    net2.load_state_dict(net.state_dict())
    opt2 = torch.optim.Adam(net2.parameters(), lr=5.0, fused=own_fused)  # lr comes from the file
    load_optimizer_state(opt2, ot, ojs)
    assert opt2.param_groups[0]["fused"] is own_fused and opt2.param_groups[0]["lr"] == 1e-2
    for n, o in ((net, opt), (net2, opt2)):
        _adam_steps(o, n, x, 1)
    torch.testing.assert_close(net2.weight, net.weight, rtol=1e-6, atol=1e-7)


def test_mismatched_module_and_optimizer_are_clear_errors():
    with pytest.raises(CheckpointError, match=r"shape of weight: checkpoint \(2, 3\) vs \(4, 3\)"):
        load_module_state(torch.nn.Linear(3, 4), torch.nn.Linear(3, 2).state_dict(), "net")
    with pytest.raises(CheckpointError, match="missing"):
        load_module_state(torch.nn.Linear(3, 4), {}, "net")
    a = torch.optim.Adam(torch.nn.Linear(3, 2).parameters())
    b = torch.optim.Adam(
        torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.Linear(2, 2)).parameters()
    )
    t, js = optimizer_state(a)
    with pytest.raises(CheckpointError, match="parameter groups"):
        load_optimizer_state(b, t, js)


def test_rng_round_trip():
    random.seed(1), np.random.seed(1), torch.manual_seed(1)
    t, js = rng_state()
    js = json.loads(json.dumps(js))  # must survive JSON
    first = (random.random(), np.random.rand(), torch.rand(1).item())
    restore_rng_state(t, js)
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == first
