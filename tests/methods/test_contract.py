"""The Method contract, checked for EVERY registered method (derived from the registry, so a new
method is covered the moment it is registered): what ``vitas.methods.base.Method`` declares, the
registry entry's family and presets, and the config round trip that checkpoints rely on."""

from __future__ import annotations

import json

import pytest
import torch

from vitas.methods.base import FAMILIES, BatchInfo, Method, MethodEntry, MethodOutput
from vitas.methods.registry import (
    build_method,
    list_methods,
    method_info,
    register_method,
    unregister_method,
)
from vitas.spec import ObsSpec

GRIPPER = ObsSpec(rgb=(2, 64, 64, 3), tactile=(2, 6, 32, 32), proprio=(2, 10))
B = 12


@pytest.fixture(autouse=True)
def _one_thread(torch_threads):
    torch_threads(1)


def _batch(spec: ObsSpec, b: int = B) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    obs = {"rgb": torch.randint(0, 256, (b, *spec.rgb), generator=g, dtype=torch.uint8)}
    if spec.tactile is not None:
        obs["tactile"] = torch.randn(b, *spec.tactile, generator=g)
    if spec.proprio is not None:
        obs["proprio"] = torch.randn(b, *spec.proprio, generator=g)
    return obs


def _info(b: int = B) -> BatchInfo:
    return BatchInfo(update_index=1, env_index=torch.arange(b) % 3, time_step=torch.arange(b),
                     episode_id=torch.zeros(b, dtype=torch.long))


def _build(name: str, **options) -> Method | None:
    """The method for the gripper spec, or None when its family documents another observation
    (a ValueError that says what it needs is the contract there)."""
    try:
        return build_method(name, GRIPPER, **{**method_info(name).preset_options("cpu"), **options})
    except ValueError as e:
        assert method_info(name).family == "il-baseline", f"{name}: {e}"
        assert "needs" in str(e) or "camera" in str(e), str(e)
        return None


@pytest.mark.parametrize("name", list_methods())
def test_entry_declares_family_presets_and_reference(name):
    e = method_info(name)
    assert isinstance(e, MethodEntry) and e.name == name and e.family in FAMILIES
    assert e.description and e.reference
    assert set(e.presets) <= {"cpu", "paper"}
    with pytest.raises(TypeError):  # presets are read-only: a caller cannot change the registry
        e.presets["cpu"]["new"] = 1  # type: ignore[index]


@pytest.mark.parametrize("name", list_methods())
def test_every_method_fulfils_the_contract(name):
    m = _build(name)
    if m is None:
        return
    assert isinstance(m, Method) and m.name == name
    assert isinstance(m.feature_dim, int) and m.feature_dim > 0
    assert isinstance(m.supports_autocast, bool)
    obs = _batch(GRIPPER)
    feats = m.encode(obs)
    assert feats.shape == (B, m.feature_dim) and feats.dtype == torch.float32
    out = m(obs, _info())
    assert isinstance(out, MethodOutput) and out.features.shape == (B, m.feature_dim)
    for k, v in out.losses.items():
        assert k.startswith("loss_") and v.dim() == 0 and torch.isfinite(v), k
    for k, v in out.metrics.items():
        assert torch.as_tensor(v).numel() == 1, k
    # the JSON config rebuilds the same method (what checkpoints and `vitas eval` rely on)
    cfg = m.config_dict()
    again = build_method(name, GRIPPER, **json.loads(json.dumps(cfg)))
    assert again.config_dict() == cfg and again.feature_dim == m.feature_dim
    seg = m.minibatch_segment()  # 0, or the trajectory-segment length its minibatches need
    assert isinstance(seg, int) and seg >= 0
    m.check_minibatch_size(B * seg if seg else B)
    with pytest.raises(ValueError):
        m.check_minibatch_size(0)


@pytest.mark.parametrize("name", list_methods("vitas") + list_methods("ablation"))
def test_vitas_family_rejects_minibatches_smaller_than_k(name):
    m = _build(name, k=16)
    m.check_minibatch_size(16)
    with pytest.raises(ValueError, match="k=16"):
        m.check_minibatch_size(15)


@pytest.mark.parametrize("name", list_methods())
def test_paper_preset_gives_the_paper_size(name):
    e = method_info(name)
    paper = e.preset_options("paper")
    cpu = e.preset_options("cpu")
    if e.family == "baseline":
        assert paper.get("size") == "paper" and cpu.get("size") == "small"
    elif e.family in ("vitas", "ablation", "reference") and name not in ("toy-mlp", "state"):
        assert "encoder_size" not in paper  # ViTaS defaults are the paper's sizes
        m = build_method(name, GRIPPER, **paper)
        assert m.config.encoder_size == "paper"
        assert build_method(name, GRIPPER, **cpu).config.encoder_size == "small"


def test_register_an_outside_method_and_reject_bad_entries():
    def build(spec: ObsSpec, **options) -> Method:
        return build_method("cnn", spec, **options)

    e = MethodEntry("outside-cnn", build, "reference", "a plugin", "tests", {"cpu": {"encoder_size": "small"}})
    register_method(e)
    try:
        assert "outside-cnn" in list_methods("reference")
        assert build_method("outside-cnn", GRIPPER, encoder_size="small").name == "outside-cnn"
        with pytest.raises(ValueError, match="already registered"):
            register_method(MethodEntry("outside-cnn", build, "reference", "again", "tests"))
    finally:
        unregister_method("outside-cnn")
    assert "outside-cnn" not in list_methods()
    with pytest.raises(ValueError, match="family"):
        MethodEntry("x", build, "no-such-family", "d", "r")
    with pytest.raises(ValueError, match="name"):
        MethodEntry("two words", build, "reference", "d", "r")
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        method_info("nope")
    with pytest.raises(ValueError, match="family"):
        list_methods("nope")


@pytest.mark.parametrize("name", list_methods())
def test_a_recorded_method_config_pins_what_a_changed_default_would_change(name):
    """Checkpoints record ``config_dict()``; resume / eval / export rebuild with
    ``pinned_method_options``: nothing when today's build equals the record, and the recorded
    value of each field that differs (as after a constructor default or a preset option changed),
    which then rebuilds the recorded method."""
    from vitas.methods.registry import pinned_method_options

    opts = method_info(name).preset_options("cpu")
    m = _build(name)
    if m is None:
        return
    rec = json.loads(json.dumps(m.config_dict()))
    assert pinned_method_options(name, GRIPPER, opts, rec) == {}
    assert pinned_method_options(name, GRIPPER, opts, None) == {}
    field = next((k for k, v in rec.items() if isinstance(v, float) and v > 0), None)
    if field is None:
        return
    old = {**rec, field: rec[field] / 2}  # "trained" with another value of that field
    pins = pinned_method_options(name, GRIPPER, opts, old)
    assert pins == {field: rec[field] / 2}
    rebuilt = build_method(name, GRIPPER, **{**opts, **pins})
    assert json.loads(json.dumps(rebuilt.config_dict())) == old
