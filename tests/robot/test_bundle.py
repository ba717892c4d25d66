"""Policy bundles (``vitas.policy``): export an IL run and a PPO run, load without the trainer,
the same actions as the in-process policies, and clear errors for missing / corrupt files."""

from __future__ import annotations

import json
import shutil
from collections import deque

import numpy as np
import pytest
import torch

from tests.il.test_il_smoke import TINY, TINY_METHOD, synthetic_demos
from tests.rl import _toys
from vitas import policy as bundles
from vitas.checkpoint import latest_checkpoint
from vitas.export import main as export_main
from vitas.il import train as il_train
from vitas.il.policy import (
    POLICY_KIND,
    DiffusionPolicy,
    DiffusionPolicyConfig,
    PolicyShapes,
    load_policy,
)
from vitas.rl.evaluate import load_agent
from vitas.rl.train import main as rl_main

# the real-robot shapes of the paper (64x64 head camera, two 16x16x1 pads) at toy network sizes
REAL16 = PolicyShapes(action_dim=3, image_size=64, tactile=(2, 16, 16), tactile_channels=1, proprio_dim=4)
TINY_CFG = {"method": "vitas", "method_options": {"embed_dim": 16, "k": 2, "latent_dim": 8},
                "down_dims": (16, 32), "horizon": 8, "n_action_steps": 4, "num_inference_steps": 4}


def tiny_policy(shapes: PolicyShapes = REAL16, **cfg) -> DiffusionPolicy:
    """An untrained Diffusion Policy with a fitted (random) normaliser."""
    torch.manual_seed(0)
    p = DiffusionPolicy(DiffusionPolicyConfig(**{**TINY_CFG, **cfg}), shapes).eval()
    rng = np.random.default_rng(0)
    data = {"action": rng.uniform(-1, 1, (50, shapes.action_dim))}
    if "proprio" in p.normalizer.keys:
        data["proprio"] = rng.uniform(-1, 1, (50, shapes.proprio_dim))
    if "tactile" in p.normalizer.keys:
        data["tactile"] = rng.uniform(0, 1, (50, *shapes.tactile))
    p.fit_normalizer(data)
    return p


def random_obs(spec, rng) -> dict[str, np.ndarray]:
    out = {}
    for k, s in spec.obs.items():
        if s.dtype == "uint8":
            out[k] = rng.integers(0, 256, s.shape).astype(np.uint8)
        else:
            out[k] = rng.uniform(0, 1, s.shape).astype(np.float32)
    return out


def reference_actions(policy: DiffusionPolicy, frames: list[dict], seed: int) -> list[np.ndarray]:
    """What ``vitas eval-il``'s rollout computes: a window of To frames (the first repeated),
    predict_action with a generator seeded ``seed``, clipped to [-1, 1]."""
    gen = torch.Generator().manual_seed(seed)
    hist: deque = deque(maxlen=policy.config.n_obs_steps)
    out = []
    for f in frames:
        if not hist:
            hist.extend([f] * policy.config.n_obs_steps)
        else:
            hist.append(f)
        batch = {k: torch.from_numpy(np.stack([h[k] for h in hist]))[None] for k in policy.obs_keys}
        a = policy.predict_action(batch, generator=gen)[0].numpy()
        out.append(np.clip(a, -1, 1))
    return out


def test_in_memory_bundle_round_trip(tmp_path, torch_threads):
    torch_threads(1)
    p = tiny_policy()
    out = bundles.save_diffusion_bundle(p, tmp_path / "b")
    assert sorted(x.name for x in out.iterdir()) == ["bundle.json", "weights.safetensors"]
    rec = json.loads((out / "bundle.json").read_text())
    assert rec["kind"] == POLICY_KIND and rec["method"] == "vitas" and rec["action_horizon"] == 4
    assert set(rec["normalizer"]) == {"action", "tactile", "proprio"}
    pol = bundles.load(out, seed=7)
    assert pol.spec.action.shape == (4, 3) and pol.spec.obs["tactile"].shape == (2, 16, 16)
    rng = np.random.default_rng(1)
    frames = [random_obs(pol.spec, rng) for _ in range(3)]
    want = reference_actions(p, frames, seed=7)
    got = [pol.act(f) for f in frames]
    for w, g in zip(want, got):
        np.testing.assert_array_equal(w, g)
    pol.reset(seed=7)  # a new episode with the same seed repeats it exactly
    np.testing.assert_array_equal(pol.act(frames[0]), got[0])
    with pytest.raises(ValueError, match="shape"):
        pol.act({**frames[0], "tactile": np.zeros((2, 8, 8), np.float32)})
    with pytest.raises(ValueError, match="NaN"):
        pol.act({**frames[0], "proprio": np.full(4, np.nan, np.float32)})


def test_il_run_exports_and_acts_exactly(tmp_path, torch_threads):
    torch_threads(1)
    demos = synthetic_demos(tmp_path / "d.zarr")
    run = tmp_path / "run"
    assert il_train.main(["--demos", str(demos), "--method", "vitas", "--max-updates", "2",
                          "--batch-size", "4", "--checkpoint-every", "2", *TINY,
                          *TINY_METHOD["vitas"], "--run-dir", str(run)]) == 0
    assert export_main([str(run), "--out", str(tmp_path / "bundle")]) == 0
    pol = bundles.load(tmp_path / "bundle", seed=3)
    assert pol.record["source"]["task"] == "stack" and pol.record["source"]["ema"] is True
    ref = load_policy(str(latest_checkpoint(run / "checkpoints", kind=POLICY_KIND)))
    assert set(pol.spec.obs) == set(ref.obs_keys)
    rng = np.random.default_rng(2)
    frames = [random_obs(pol.spec, rng) for _ in range(2)]
    for w, g in zip(reference_actions(ref, frames, seed=3), [pol.act(f) for f in frames]):
        np.testing.assert_array_equal(w, g)
    # the out folder must be new
    assert export_main([str(run), "--out", str(tmp_path / "bundle")]) == 2


def test_ppo_run_exports_and_acts_like_the_agent(tmp_path, torch_threads):
    torch_threads(1)
    _toys.register()
    run = tmp_path / "ppo"
    assert rl_main([*_toys.TOY_ARGS, "--total-steps", "256", "--eval-episodes", "0",
                    "--precision", "fp32", "--run-dir", str(run)]) == 0
    assert export_main([str(run), "--out", str(tmp_path / "bundle")]) == 0
    pol = bundles.load(tmp_path / "bundle")
    assert pol.kind == "ppo" and pol.spec.action.shape[0] == 1
    assert pol.record["source"]["task"] == _toys.TOY_TASK and pol.record["source"]["step"] == 256
    method, actor, _, meta = load_agent(latest_checkpoint(run / "checkpoints", kind="ppo"),
                                        torch.device("cpu"))
    norm = meta["_obs_normalizer"]
    method.eval()
    rng = np.random.default_rng(3)
    frames = [random_obs(pol.spec, rng) for _ in range(3)]
    frames = [{**f, "proprio": f["proprio"] * 4 - 2} if "proprio" in f else f for f in frames]
    fs = pol.n_obs_steps
    hist: deque = deque([frames[0]] * fs, maxlen=fs)  # the frame stack's "reset" padding
    for i, f in enumerate(frames):
        if i:
            hist.append(f)
        obs = {k: np.stack([h[k] for h in hist])[None] for k in pol.spec.obs}
        with torch.no_grad():
            feats = method.encode({k: torch.from_numpy(np.ascontiguousarray(v))
                                   for k, v in norm(obs).items()})
            want = np.clip(actor.dist(feats).mean.numpy(), -1, 1)
        np.testing.assert_array_equal(pol.act(f), want)


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("bundle") / "b"
    torch.set_num_threads(1)
    return bundles.save_diffusion_bundle(tiny_policy(), out)


def _copy(bundle_dir, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(bundle_dir, dst)
    return dst


def _edit_json(path, fn):
    rec = json.loads((path / "bundle.json").read_text())
    fn(rec)
    (path / "bundle.json").write_text(json.dumps(rec))


@pytest.mark.parametrize("case, match", [
    ("no_folder", "is not a folder"),
    ("no_json", "bundle.json is missing"),
    ("bad_json", "not valid JSON"),
    ("no_weights", "weights file weights.safetensors is missing"),
    ("flipped_byte", "sha256"),
    ("format", "field 'format'"),
    ("version", "field 'version'"),
    ("missing_field", "missing field 'normalizer'"),
    ("kind", "field 'kind'"),
    ("obs_spec", "field 'obs_spec'"),
    ("obs_keys", "field 'obs_keys'"),
    ("normalizer", "field 'normalizer'"),
    ("action_horizon", "'action_horizon'"),
    ("method", "fields 'method'"),
])
def test_bad_bundles_raise_clear_errors(bundle_dir, tmp_path, case, match):
    b = _copy(bundle_dir, tmp_path)
    if case == "no_folder":
        b = tmp_path / "nothing"
    elif case == "no_json":
        (b / "bundle.json").unlink()
    elif case == "bad_json":
        (b / "bundle.json").write_text("{not json")
    elif case == "no_weights":
        (b / "weights.safetensors").unlink()
    elif case == "flipped_byte":
        data = bytearray((b / "weights.safetensors").read_bytes())
        data[-10] ^= 0xFF
        (b / "weights.safetensors").write_bytes(bytes(data))
    elif case == "format":
        _edit_json(b, lambda r: r.update(format="something-else"))
    elif case == "version":
        _edit_json(b, lambda r: r.update(version=99))
    elif case == "missing_field":
        _edit_json(b, lambda r: r.pop("normalizer"))
    elif case == "kind":
        _edit_json(b, lambda r: r.update(kind="gpt"))
    elif case == "obs_spec":
        _edit_json(b, lambda r: r["obs_spec"].update(tactile=[2, 2, 8, 8]))
    elif case == "obs_keys":
        _edit_json(b, lambda r: r.update(obs_keys=["rgb"]))
    elif case == "normalizer":
        _edit_json(b, lambda r: r["normalizer"].pop("tactile"))
    elif case == "action_horizon":
        _edit_json(b, lambda r: r.update(action_horizon=5))
    elif case == "method":
        _edit_json(b, lambda r: r["policy"]["config"].update(method="no-such-method"))
    with pytest.raises(bundles.BundleError, match=match):
        bundles.load(b)


def test_export_errors(tmp_path):
    with pytest.raises(bundles.BundleError, match="does not exist"):
        bundles.export_bundle(tmp_path / "nope", tmp_path / "out")
    (tmp_path / "empty" / "checkpoints").mkdir(parents=True)
    with pytest.raises(bundles.BundleError, match="no valid"):
        bundles.export_bundle(tmp_path / "empty", tmp_path / "out")
    assert not (tmp_path / "out").exists()
