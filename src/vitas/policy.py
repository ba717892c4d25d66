"""Self-contained policy bundles: export a trained run, load it without the trainers.

  vitas export runs/insertion-easy__dp-vitas__s1__... --out bundles/insertion
  >>> import vitas.policy
  >>> pol = vitas.policy.load("bundles/insertion")
  >>> pol.reset(seed=0)
  >>> chunk = pol.act({"rgb": rgb, "tactile": tactile, "proprio": proprio})  # one control step

A bundle is ONE folder with two files:

  weights.safetensors   every tensor of the networks (float32; IL: the EMA weights unless
                        exported with --no-ema), normaliser buffers excepted
  bundle.json           {"format": "vitas-policy-bundle", "version": 1, "kind":
                        "diffusion-policy" | "ppo", "weights_file", "sha256" (of the weights),
                        "tensors": {name: [dtype, shape]}, "dtype": "float32", "method",
                        "method_options", "obs_spec" (the frame-stacked ObsSpec the method was
                        built for), "obs_keys" (the keys the method reads), "n_obs_steps",
                        "action_dim", "action_horizon" (rows of one returned chunk),
                        "normalizer" (statistics as JSON numbers), "policy" (the network's
                        constructor arguments), "source" (run, checkpoint, step, task, ...)}

Nothing is unpickled. ``load`` validates the JSON, the hash, the tensor names and shapes and the
spec, and raises ``BundleError`` (a ValueError) naming the file and the field.

``act(obs)`` takes ONE time step (rgb uint8 [H, W, 3], tactile float32 [P*C, Ht, Wt], proprio
float32 [D]) and keeps the history itself (``n_obs_steps`` frames; the first observation after
``reset`` repeated, as ``vitas eval-il`` and the frame-stack wrapper do). It returns the action
chunk float32 [action_horizon, action_dim] clipped to the [-1, 1] action box, as the training
environments receive it: a Diffusion Policy's executed window (steps To-1 .. To-1+Na of the
sampled sequence, sampled with the bundle's own torch generator, seeded by ``reset(seed)``); a
PPO policy's deterministic (mean) action, [1, action_dim].
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
from collections import deque
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

import vitas
from vitas.checkpoint import (
    CheckpointError,
    atomic_write_text,
    latest_checkpoint,
    load_checkpoint,
    load_module_state,
    read_checkpoint_meta,
    unprefixed,
)
from vitas.client import ArraySpec, PolicySpec
from vitas.il.policy import POLICY_KIND, DiffusionPolicy, load_policy, observation_keys
from vitas.methods.base import Method
from vitas.methods.registry import build_method, method_config_pins
from vitas.rl.config import TrainConfig, pin_task_options
from vitas.rl.ppo import ActorCritic, ObsNormalizer
from vitas.spec import ObsSpec

FORMAT = "vitas-policy-bundle"
VERSION = 1
BUNDLE_JSON = "bundle.json"
WEIGHTS = "weights.safetensors"
PPO_KIND = "ppo"
KINDS = (POLICY_KIND, PPO_KIND)
_NORM_PREFIX = "normalizer."


class BundleError(ValueError):
    """A bundle file is missing, corrupt, or does not match what it declares."""


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# the served spec of a bundle
# ---------------------------------------------------------------------------------------------
def served_spec(kind: str, method: str, obs_spec: ObsSpec, obs_keys: tuple[str, ...],
                action_horizon: int, action_dim: int, extra: dict[str, Any] | None = None) -> PolicySpec:
    """The per-step observation spec (the keys read, frame axis dropped) and the chunk shape."""
    obs: dict[str, ArraySpec] = {}
    for k in obs_keys:
        if k in obs_spec.camera_keys:
            obs[k] = ArraySpec("uint8", tuple(obs_spec.rgb[1:]))  # type: ignore[index]
        elif k == "tactile":
            obs[k] = ArraySpec("float32", tuple(obs_spec.tactile[1:]))  # type: ignore[index]
        elif k == "proprio":
            obs[k] = ArraySpec("float32", tuple(obs_spec.proprio[1:]))  # type: ignore[index]
    raw = sum(int(np.prod(s.shape)) * np.dtype(s.dtype).itemsize for s in obs.values())
    return PolicySpec(
        kind=kind, method=method, obs=obs, action=ArraySpec("float32", (action_horizon, action_dim)),
        n_obs_steps=obs_spec.frames, tactile_channels=obs_spec.tactile_channels,
        max_message_bytes=max(1 << 20, 2 * raw + (64 << 10)), extra=dict(extra or {}),
    )


def _obs_spec_from_json(d: Any, where: str) -> ObsSpec:
    try:
        return ObsSpec(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})
    except (TypeError, ValueError, AttributeError) as e:
        raise BundleError(f"{where}: field 'obs_spec' is invalid ({e})") from e


# ---------------------------------------------------------------------------------------------
# loaded policies
# ---------------------------------------------------------------------------------------------
class BundlePolicy:
    """A loaded bundle: ``spec`` (PolicySpec), ``obs_spec`` (ObsSpec), ``reset``, ``act``."""

    kind = ""

    def __init__(self, record: dict[str, Any], obs_spec: ObsSpec, obs_keys: tuple[str, ...],
                 device: torch.device, seed: int) -> None:
        self.record, self.obs_spec, self.obs_keys, self.device = record, obs_spec, obs_keys, device
        self.n_obs_steps = obs_spec.frames
        self.spec = served_spec(self.kind, record["method"], obs_spec, obs_keys,
                                int(record["action_horizon"]), int(record["action_dim"]),
                                {k: record.get("source", {}).get(k) for k in ("task", "step")})
        self._hist: deque = deque(maxlen=self.n_obs_steps)
        self.generator = torch.Generator(device=device)
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """A new episode: clear the observation history; re-seed the sampler when ``seed``."""
        self._hist.clear()
        if seed is not None:
            self.generator.manual_seed(int(seed))

    def check_obs(self, obs: dict[str, Any]) -> dict[str, np.ndarray]:
        """ValueError unless ``obs`` holds every key of the spec with its shape and dtype, finite."""
        out = {}
        for k, s in self.spec.obs.items():
            if k not in obs:
                raise ValueError(f"observation has no key {k!r} (needs {list(self.spec.obs)})")
            x = np.array(obs[k], copy=True)  # the history must not follow the caller's buffers
            if x.shape != s.shape:
                raise ValueError(f"obs[{k!r}] has shape {x.shape}, the bundle needs {s.shape}")
            if x.dtype.name != s.dtype:
                raise ValueError(f"obs[{k!r}] has dtype {x.dtype}, the bundle needs {s.dtype}")
            if x.dtype.kind == "f" and not np.isfinite(x).all():
                raise ValueError(f"obs[{k!r}] holds NaN or infinite values")
            out[k] = x
        return out

    def _window(self, obs: dict[str, Any]) -> dict[str, np.ndarray]:
        """Append one step; the stacked window {key: [To, ...]} (first step repeated after reset)."""
        frame = self.check_obs(obs)
        if not self._hist:
            self._hist.extend([frame] * self.n_obs_steps)
        else:
            self._hist.append(frame)
        return {k: np.stack([h[k] for h in self._hist]) for k in self.obs_keys}

    def act(self, obs: dict[str, Any]) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def warm_up(self) -> float:
        """One ``act`` on an all-zero observation, so that the first real request does not pay
        for compiling the sampler's U-Net step (ONNX export or trace, ~0.5-1 s); then the state
        of a fresh episode with the sampler's generator as it was. Returns the seconds taken."""
        state = self.generator.get_state()
        t0 = time.perf_counter()
        try:
            self.act(self.spec.example_observation())
        finally:
            self._hist.clear()
            self.generator.set_state(state)
        return time.perf_counter() - t0


class DiffusionBundlePolicy(BundlePolicy):
    kind = POLICY_KIND

    def __init__(self, record: dict[str, Any], policy: DiffusionPolicy, device: torch.device,
                 seed: int, **predict_kw: Any) -> None:
        self.policy = policy
        self.predict_kw = {k: v for k, v in predict_kw.items() if v is not None}
        super().__init__(record, policy.spec, policy.obs_keys, device, seed)

    @torch.no_grad()
    def act(self, obs: dict[str, Any]) -> np.ndarray:
        win = self._window(obs)
        batch = {k: torch.from_numpy(v)[None] for k, v in win.items()}
        a = self.policy.predict_action(batch, generator=self.generator, **self.predict_kw)[0]
        return np.clip(a.cpu().numpy().astype(np.float32), -1.0, 1.0)


class PPOBundlePolicy(BundlePolicy):
    kind = PPO_KIND

    def __init__(self, record: dict[str, Any], method: Method, actor: ActorCritic,
                 obs_norm: ObsNormalizer, obs_spec: ObsSpec, device: torch.device, seed: int) -> None:
        self.method, self.actor, self.obs_norm = method.eval(), actor.eval(), obs_norm
        super().__init__(record, obs_spec, observation_keys(method, obs_spec), device, seed)

    @torch.no_grad()
    def act(self, obs: dict[str, Any]) -> np.ndarray:
        win = {k: v[None] for k, v in self._window(obs).items()}
        win = self.obs_norm(win)
        feats = self.method.encode({k: torch.from_numpy(np.ascontiguousarray(v)).to(self.device)
                                    for k, v in win.items()})
        mean = self.actor.dist(feats).mean
        return np.clip(mean.cpu().numpy().astype(np.float32), -1.0, 1.0)


# ---------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------
def _write_bundle(out: str | Path, tensors: dict[str, torch.Tensor], record: dict[str, Any]) -> Path:
    """Write the folder atomically: built in a temporary sibling folder, then renamed to ``out``."""
    out = Path(out)
    if out.exists():
        raise BundleError(f"{out} already exists; choose a new --out folder (or delete it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        flat = {k: v.detach().to("cpu", torch.float32 if v.is_floating_point() else v.dtype)
                .contiguous().clone() for k, v in tensors.items()}
        save_file(flat, str(tmp / WEIGHTS))
        with open(tmp / WEIGHTS, "rb+") as f:
            os.fsync(f.fileno())
        record = {
            "format": FORMAT, "version": VERSION, **record, "weights_file": WEIGHTS,
            "sha256": _sha256(tmp / WEIGHTS), "dtype": "float32",
            "tensors": {k: [str(v.dtype).removeprefix("torch."), list(v.shape)] for k, v in flat.items()},
            "vitas_version": vitas.__version__,
        }
        atomic_write_text(tmp / BUNDLE_JSON, json.dumps(record, indent=1))
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def save_diffusion_bundle(policy: DiffusionPolicy, out: str | Path,
                          source: dict[str, Any] | None = None) -> Path:
    """Bundle an in-memory Diffusion Policy (its current weights and fitted normaliser)."""
    if policy.config.action_mode != "delta":  # a served chunk would need the client's positions
        raise BundleError(f"a policy with action_mode={policy.config.action_mode!r} cannot be "
                          "bundled yet: `vitas serve` sends env actions (deltas); evaluate it "
                          "with `vitas eval-il`")
    state = policy.state_dict()
    norm = {}
    for k in policy.normalizer.keys:
        s, o = (state[f"{_NORM_PREFIX}{k}_{n}"] for n in ("scale", "offset"))
        norm[k] = {"shape": list(s.shape), "scale": s.float().flatten().tolist(),
                   "offset": o.float().flatten().tolist()}
    cfg = policy.config
    record = {
        "kind": POLICY_KIND, "method": cfg.method, "method_options": cfg.method_options,
        "obs_spec": asdict(policy.spec), "obs_keys": list(policy.obs_keys),
        "n_obs_steps": cfg.n_obs_steps, "action_dim": policy.shapes.action_dim,
        "action_horizon": cfg.n_action_steps, "normalizer": norm, "policy": policy.config_dict(),
        "source": dict(source or {}),
    }
    weights = {k: v for k, v in state.items() if not k.startswith(_NORM_PREFIX)}
    return _write_bundle(out, weights, record)


def save_ppo_bundle(method: Method, actor: ActorCritic, obs_norm: ObsNormalizer, spec: ObsSpec,
                    method_options: dict[str, Any], out: str | Path,
                    source: dict[str, Any] | None = None) -> Path:
    """Bundle a PPO agent (method + actor-critic + observation normaliser)."""
    hidden = [m.out_features for m in actor.actor_mean if isinstance(m, torch.nn.Linear)][:-1]
    record = {
        "kind": PPO_KIND, "method": method.name, "method_options": method_options,
        "obs_spec": asdict(spec), "obs_keys": list(observation_keys(method, spec)),
        "n_obs_steps": spec.frames, "action_dim": int(actor.actor_logstd.shape[0]),
        "action_horizon": 1, "normalizer": obs_norm.state_dict(),
        "policy": {"hidden_sizes": hidden, "feature_dim": method.feature_dim,
                   "log_std_init": float(actor.actor_logstd.detach().mean())},
        "source": dict(source or {}),
    }
    tensors = {**{f"method/{k}": v for k, v in method.state_dict().items()},
               **{f"policy/{k}": v for k, v in actor.state_dict().items()}}
    return _write_bundle(out, tensors, record)


def _resolve(run: str | Path, checkpoint: str | Path | None) -> tuple[Path, str]:
    """(checkpoint base, kind) of a run folder's newest checkpoint or of a checkpoint path."""
    if checkpoint is not None:
        base = Path(checkpoint)
    else:
        p = Path(run)
        if not p.exists():
            raise BundleError(f"run {p} does not exist")
        if p.is_dir():
            folder = p / "checkpoints" if (p / "checkpoints").is_dir() else p
            found = [b for b in (latest_checkpoint(folder, kind=k) for k in KINDS) if b is not None]
            if not found:
                raise BundleError(f"no valid diffusion-policy or ppo checkpoint in {folder}")
            base = found[0]
        else:
            base = p
    base = base.with_suffix("") if base.suffix in (".json", ".safetensors") else base
    kind = read_checkpoint_meta(base)["kind"]
    if kind not in KINDS:
        raise BundleError(f"{base}.json is a {kind!r} checkpoint; a bundle needs one of {KINDS}")
    return base, kind


def export_bundle(run: str | Path, out: str | Path, checkpoint: str | Path | None = None,
                  use_ema: bool = True) -> Path:
    """Bundle a run folder's newest checkpoint (or ``checkpoint``) into the new folder ``out``."""
    base, kind = _resolve(run, checkpoint)
    if kind == POLICY_KIND:
        meta = read_checkpoint_meta(base, kind)["meta"]
        policy = load_policy(str(base), use_ema=use_ema)
        source = {"run": str(run), "checkpoint": str(base), "step": meta.get("update"),
                  "task": meta.get("task"), "env_options": meta.get("env_options", {}), "ema": use_ema}
        return save_diffusion_bundle(policy, out, source)
    tensors, meta = load_checkpoint(base, kind=PPO_KIND)
    cfg = TrainConfig.from_dict(
        pin_task_options(meta["config"], meta.get("spec"), meta.get("task_options"))
    )
    spec = _obs_spec_from_json(meta["spec"], f"{base}.json")
    kwargs = dict(meta["method_kwargs"])
    method = build_method(meta["method"], spec, **kwargs)
    pins = method_config_pins(method, meta.get("method_config"))  # a default changed since
    if pins:
        kwargs.update(pins)
        method = build_method(meta["method"], spec, **kwargs)
    actor = ActorCritic(method.feature_dim, int(meta["action_dim"]), tuple(cfg.hidden_sizes),
                        float(cfg.log_std_init))
    load_module_state(method, unprefixed("method", tensors), f"method {meta['method']!r}")
    load_module_state(actor, unprefixed("policy", tensors), "actor-critic")
    norm_state = meta.get("obs_normalizer") or {"keys": [], "clip": 10.0, "stats": {}}
    obs_norm = _obs_normalizer(norm_state, f"{base}.json")
    source = {"run": str(run), "checkpoint": str(base), "step": meta["counters"]["global_step"],
              "task": cfg.task, "env_options": cfg.env_kwargs}
    return save_ppo_bundle(method, actor, obs_norm, spec, kwargs, out, source)


def _obs_normalizer(state: Any, where: str) -> ObsNormalizer:
    try:
        dims = {k: len(v[0]) for k, v in state["stats"].items()}
        norm = ObsNormalizer(tuple(state["keys"]), dims, clip=float(state["clip"]))
        norm.load_state_dict(state)
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise BundleError(f"{where}: field 'normalizer' is invalid ({e})") from e
    return norm


# ---------------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------------
_REQUIRED = ("kind", "weights_file", "sha256", "tensors", "method", "method_options", "obs_spec",
             "obs_keys", "n_obs_steps", "action_dim", "action_horizon", "normalizer", "policy")


def read_bundle_record(bundle: str | Path) -> dict[str, Any]:
    """Read and validate ``bundle/bundle.json`` (no tensors loaded)."""
    folder = Path(bundle)
    path = folder / BUNDLE_JSON
    if not folder.is_dir():
        raise BundleError(f"bundle {folder} is not a folder")
    if not path.is_file():
        raise BundleError(f"bundle {folder}: {BUNDLE_JSON} is missing")
    try:
        record = json.loads(path.read_text("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise BundleError(f"{path} is corrupt (not valid JSON: {e})") from e
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise BundleError(f"{path} is not a vitas policy bundle (field 'format' is not {FORMAT!r})")
    if record.get("version") != VERSION:
        raise BundleError(f"{path}: field 'version' is {record.get('version')!r}, this code reads {VERSION}")
    for key in _REQUIRED:
        if key not in record:
            raise BundleError(f"{path} is corrupt (missing field {key!r})")
    if record["kind"] not in KINDS:
        raise BundleError(f"{path}: field 'kind' is {record['kind']!r}; allowed: {KINDS}")
    return record


def _load_tensors(folder: Path, record: dict[str, Any]) -> dict[str, torch.Tensor]:
    wf = folder / str(record["weights_file"])
    if not wf.is_file():
        raise BundleError(f"bundle {folder}: weights file {wf.name} is missing")
    digest = _sha256(wf)
    if digest != record["sha256"]:
        raise BundleError(f"{wf} is corrupt (sha256 {digest[:12]}... differs from the "
                          f"{str(record['sha256'])[:12]}... in {BUNDLE_JSON} field 'sha256')")
    try:
        tensors = load_file(str(wf))
    except (SafetensorError, OSError, ValueError) as e:
        raise BundleError(f"{wf} is corrupt: {e}") from e
    declared = record["tensors"]
    if set(tensors) != set(declared):
        missing = sorted(set(declared) - set(tensors))[:5]
        extra = sorted(set(tensors) - set(declared))[:5]
        raise BundleError(f"{wf}: tensor names differ from {BUNDLE_JSON} field 'tensors' "
                          f"(missing {missing}, extra {extra})")
    for k, (dt, shp) in declared.items():
        if list(tensors[k].shape) != list(shp) or str(tensors[k].dtype).removeprefix("torch.") != dt:
            raise BundleError(f"{wf}: tensor {k!r} is {tensors[k].dtype} {list(tensors[k].shape)}, "
                              f"{BUNDLE_JSON} field 'tensors' says {dt} {shp}")
    return tensors


def load(bundle: str | Path, device: str | torch.device = "cpu", seed: int = 0,
         inference: str | None = None, num_inference_steps: int | None = None,
         runtime: str | None = None) -> BundlePolicy:
    """Load a bundle folder -> a policy with ``.spec``, ``.reset(seed)``, ``.act(obs)``.

    ``seed`` seeds the sampler (Diffusion Policy); ``inference`` / ``num_inference_steps``
    override the bundled sampler settings (e.g. DDIM 8 steps); ``runtime`` picks what runs the
    U-Net step (``vitas.il.policy.SAMPLER_RUNTIMES``, default "auto"; PPO bundles ignore it).
    BundleError on a bad bundle.
    """
    folder = Path(bundle)
    record = read_bundle_record(folder)
    where = str(folder / BUNDLE_JSON)
    tensors = _load_tensors(folder, record)
    dev = torch.device(device)
    obs_spec = _obs_spec_from_json(record["obs_spec"], where)
    try:
        if record["kind"] == POLICY_KIND:
            policy = DiffusionPolicy.from_config_dict(record["policy"])
        else:
            method = build_method(record["method"], obs_spec, **record["method_options"])
            p = record["policy"]
            actor = ActorCritic(method.feature_dim, int(record["action_dim"]),
                                tuple(p["hidden_sizes"]), float(p["log_std_init"]))
    except (KeyError, TypeError, ValueError) as e:
        raise BundleError(f"{where}: fields 'method' / 'method_options' / 'policy' do not build "
                          f"a network ({type(e).__name__}: {e})") from e
    try:
        if record["kind"] == POLICY_KIND:
            norm = record["normalizer"]
            state = dict(tensors)
            for k in policy.normalizer.keys:
                if k not in norm:
                    raise BundleError(f"{where}: field 'normalizer' has no statistics for {k!r}")
                for n in ("scale", "offset"):
                    state[f"{_NORM_PREFIX}{k}_{n}"] = torch.tensor(
                        norm[k][n], dtype=torch.float32).reshape(norm[k]["shape"])
            load_module_state(policy, state, "diffusion policy")
        else:
            load_module_state(method, unprefixed("method", tensors), f"method {record['method']!r}")
            load_module_state(actor, unprefixed("policy", tensors), "actor-critic")
    except BundleError:
        raise
    except CheckpointError as e:
        raise BundleError(f"{folder / record['weights_file']}: {e}") from e
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise BundleError(f"{where}: field 'normalizer' is invalid ({type(e).__name__}: {e})") from e
    if record["kind"] == POLICY_KIND:
        if asdict(policy.spec) != asdict(obs_spec):
            raise BundleError(f"{where}: field 'obs_spec' {asdict(obs_spec)} does not match the "
                              f"policy's {asdict(policy.spec)}")
        if (policy.config.n_action_steps, policy.shapes.action_dim) != (
                int(record["action_horizon"]), int(record["action_dim"])):
            raise BundleError(f"{where}: fields 'action_horizon' / 'action_dim' "
                              f"({record['action_horizon']}, {record['action_dim']}) differ from the "
                              f"policy's ({policy.config.n_action_steps}, {policy.shapes.action_dim})")
        out: BundlePolicy = DiffusionBundlePolicy(record, policy.to(dev).eval(), dev, seed,
                                                  inference=inference,
                                                  num_inference_steps=num_inference_steps,
                                                  runtime=runtime)
    else:
        obs_norm = _obs_normalizer(record["normalizer"], where)
        out = PPOBundlePolicy(record, method.to(dev), actor.to(dev), obs_norm, obs_spec, dev, seed)
    if list(out.obs_keys) != list(record["obs_keys"]):
        raise BundleError(f"{where}: field 'obs_keys' {record['obs_keys']} differs from the keys "
                          f"the method reads {list(out.obs_keys)}")
    if out.n_obs_steps != int(record["n_obs_steps"]):
        raise BundleError(f"{where}: field 'n_obs_steps' {record['n_obs_steps']} differs from "
                          f"the obs_spec's {out.n_obs_steps} frames")
    return out
