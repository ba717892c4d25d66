"""Atomic, pickle-free checkpoints: safetensors for tensors + a JSON file for everything else.

Generic (used by the PPO trainer in ``vitas.rl`` and the Diffusion-Policy trainer in ``vitas.il``).
A checkpoint named ``<dir>/step_000004096`` is two files:

  step_000004096.safetensors   every tensor (model weights, optimizer moments, torch RNG state)
  step_000004096.json          {"format": "vitas-checkpoint", "version": 1, "kind": ...,
                                "tensors_file": ..., "sha256": ..., "tensors": {name: [dtype,
                                shape]}, "meta": <caller's JSON: config, counters, scalars>}

Both are written to a temporary file in the same folder, flushed, fsync'ed and moved into place
with ``os.replace`` (atomic on POSIX), tensors first and the JSON last: the JSON is the commit
record, and it pins the tensor file by its SHA-256. A process killed at any moment therefore
leaves either the previous checkpoint or the new one, never a half-written one that loads.
``load_checkpoint`` validates the JSON, the hash and the tensor names, and raises
``CheckpointError`` (a ValueError) with the file name and what is wrong. Nothing is ever
unpickled: no ``torch.load``, no ``pickle``.

Helpers turn an optimizer's ``state_dict`` and the Python / NumPy / torch RNG states into
(tensors, JSON) pairs and back, so callers can store them with their weights.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import re
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import Tensor

FORMAT = "vitas-checkpoint"
VERSION = 1
_STEP_RE = re.compile(r"^step_(\d+)\.json$")


class CheckpointError(ValueError):
    """A checkpoint file is missing, corrupt, or does not match what the caller expects."""


# ---------------------------------------------------------------------------------------------
# atomic file writes
# ---------------------------------------------------------------------------------------------
def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temp file in the same folder + ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (tuple, set)):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"checkpoint meta value of type {type(o).__name__} is not JSON-serialisable")


# ---------------------------------------------------------------------------------------------
# save / load
# ---------------------------------------------------------------------------------------------
def _base(path: str | Path) -> Path:
    """``dir/step_1.json`` / ``dir/step_1.safetensors`` / ``dir/step_1`` -> ``dir/step_1``."""
    p = Path(path)
    if p.suffix in (".json", ".safetensors"):
        p = p.with_suffix("")
    return p


def save_checkpoint(
    path: str | Path, tensors: dict[str, Tensor], meta: dict[str, Any], kind: str = "generic"
) -> Path:
    """Save ``tensors`` and the JSON-serialisable ``meta`` atomically; returns the JSON path.

    ``path`` is the checkpoint's base name (``.json`` / ``.safetensors`` suffixes are added).
    Tensors are copied to CPU and made contiguous (safetensors refuses shared storage).
    ``kind`` is a short label ("ppo", "diffusion-policy") checked again by ``load_checkpoint``.
    """
    base = _base(path)
    base.parent.mkdir(parents=True, exist_ok=True)
    flat = {k: v.detach().to("cpu").contiguous().clone() for k, v in tensors.items()}
    bad = [k for k, v in flat.items() if not isinstance(v, Tensor)]
    if bad:
        raise TypeError(f"non-tensor values in checkpoint tensors: {bad}")
    st_path = base.with_suffix(".safetensors")
    json_path = base.with_suffix(".json")
    fd, tmp = tempfile.mkstemp(prefix=f".{st_path.name}.", suffix=".tmp", dir=base.parent)
    os.close(fd)
    try:
        save_file(flat, tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, st_path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    record = {
        "format": FORMAT,
        "version": VERSION,
        "kind": kind,
        "tensors_file": st_path.name,
        "sha256": _sha256(st_path),
        "tensors": {
            k: [str(v.dtype).removeprefix("torch."), list(v.shape)] for k, v in flat.items()
        },
        "meta": meta,
    }
    atomic_write_text(json_path, json.dumps(record, indent=1, default=_json_default))
    return json_path


def read_checkpoint_meta(path: str | Path, kind: str | None = None) -> dict[str, Any]:
    """Read and validate only the JSON record of a checkpoint (cheap; no tensors loaded)."""
    json_path = _base(path).with_suffix(".json")
    if not json_path.is_file():
        raise CheckpointError(f"checkpoint {json_path} does not exist")
    try:
        record = json.loads(json_path.read_text("utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"checkpoint {json_path} is corrupt (not valid JSON: {e})") from e
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise CheckpointError(f"{json_path} is not a vitas checkpoint (format field missing)")
    if record.get("version") != VERSION:
        raise CheckpointError(
            f"{json_path}: checkpoint version {record.get('version')!r}, this code reads {VERSION}"
        )
    if kind is not None and record.get("kind") != kind:
        raise CheckpointError(
            f"{json_path} is a {record.get('kind')!r} checkpoint, expected a {kind!r} checkpoint"
        )
    for key in ("tensors_file", "sha256", "tensors", "meta"):
        if key not in record:
            raise CheckpointError(f"checkpoint {json_path} is corrupt (missing field {key!r})")
    return record


def load_checkpoint(
    path: str | Path, kind: str | None = None
) -> tuple[dict[str, Tensor], dict[str, Any]]:
    """Load and validate a checkpoint; returns ``(tensors, meta)`` (tensors on CPU).

    Raises CheckpointError when the JSON or the tensor file is missing or corrupt, the tensor
    file's hash differs from the one recorded, or ``kind`` differs.
    """
    record = read_checkpoint_meta(path, kind)
    json_path = _base(path).with_suffix(".json")
    st_path = json_path.parent / record["tensors_file"]
    if not st_path.is_file():
        raise CheckpointError(f"checkpoint tensor file {st_path} is missing")
    digest = _sha256(st_path)
    if digest != record["sha256"]:
        raise CheckpointError(
            f"checkpoint tensor file {st_path} is corrupt (sha256 {digest[:12]}... differs from "
            f"the {record['sha256'][:12]}... recorded in {json_path.name})"
        )
    try:
        tensors = load_file(str(st_path))
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"checkpoint tensor file {st_path} is corrupt: {e}") from e
    if set(tensors) != set(record["tensors"]):
        missing = sorted(set(record["tensors"]) - set(tensors))[:5]
        extra = sorted(set(tensors) - set(record["tensors"]))[:5]
        raise CheckpointError(f"{st_path}: tensor names differ (missing {missing}, extra {extra})")
    return tensors, record["meta"]


def checkpoint_step(path: str | Path) -> int:
    """The step number in a checkpoint name ``step_<N>``."""
    m = re.match(r"^step_(\d+)$", _base(path).name)
    if not m:
        raise CheckpointError(f"{path} is not named step_<N>")
    return int(m.group(1))


def list_checkpoints(folder: str | Path) -> list[Path]:
    """Checkpoint base paths (``folder/step_<N>``) that have a JSON record, sorted by step."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = []
    for p in folder.iterdir():
        m = _STEP_RE.match(p.name)
        if m:
            found.append((int(m.group(1)), p.with_suffix("")))
    return [p for _, p in sorted(found)]


def latest_checkpoint(folder: str | Path, kind: str | None = None) -> Path | None:
    """The newest checkpoint in ``folder`` whose JSON record validates (None when none)."""
    for base in reversed(list_checkpoints(folder)):
        try:
            read_checkpoint_meta(base, kind)
        except CheckpointError:
            continue
        return base
    return None


def checkpoint_name(folder: str | Path, step: int) -> Path:
    """``folder/step_<step, 10 digits>`` (sorts by name and by step alike)."""
    return Path(folder) / f"step_{int(step):010d}"


def prune_checkpoints(folder: str | Path, keep: int, protect: tuple[Path, ...] = ()) -> None:
    """Delete all but the newest ``keep`` checkpoints (and never those in ``protect``)."""
    ckpts = list_checkpoints(folder)
    protect_names = {_base(p).name for p in protect}
    for base in ckpts[: max(0, len(ckpts) - keep)]:
        if base.name in protect_names:
            continue
        # JSON first: a checkpoint without its record is ignored by list_checkpoints.
        base.with_suffix(".json").unlink(missing_ok=True)
        base.with_suffix(".safetensors").unlink(missing_ok=True)


# ---------------------------------------------------------------------------------------------
# modules, optimizers, RNG
# ---------------------------------------------------------------------------------------------
def prefixed(prefix: str, state: dict[str, Tensor]) -> dict[str, Tensor]:
    """``{prefix/name: tensor}`` from a state_dict."""
    return {f"{prefix}/{k}": v for k, v in state.items()}


def unprefixed(prefix: str, tensors: dict[str, Tensor]) -> dict[str, Tensor]:
    """Inverse of ``prefixed``: the entries under ``prefix/`` with the prefix removed."""
    p = prefix + "/"
    return {k[len(p) :]: v for k, v in tensors.items() if k.startswith(p)}


def load_module_state(module: torch.nn.Module, state: dict[str, Tensor], what: str) -> None:
    """``module.load_state_dict(state)`` with a CheckpointError naming ``what`` on mismatch."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    extra = sorted(set(state) - set(own))
    shape_bad = [k for k in own if k in state and tuple(own[k].shape) != tuple(state[k].shape)]
    if missing or extra or shape_bad:
        detail = []
        if missing:
            detail.append(f"missing {missing[:4]}")
        if extra:
            detail.append(f"unexpected {extra[:4]}")
        if shape_bad:
            k = shape_bad[0]
            detail.append(
                f"shape of {k}: checkpoint {tuple(state[k].shape)} vs {tuple(own[k].shape)}"
            )
        raise CheckpointError(f"checkpoint does not match the {what}: " + "; ".join(detail))
    module.load_state_dict(state)


def optimizer_state(
    opt: torch.optim.Optimizer, prefix: str = "optim"
) -> tuple[dict[str, Tensor], dict]:
    """Split ``opt.state_dict()`` into tensors (``prefix/state/<pid>/<key>``) and JSON."""
    sd = opt.state_dict()
    tensors: dict[str, Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, st in sd["state"].items():
        for key, val in st.items():
            if isinstance(val, Tensor):
                tensors[f"{prefix}/state/{pid}/{key}"] = val
            else:
                scalars.setdefault(str(pid), {})[key] = val
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def load_optimizer_state(
    opt: torch.optim.Optimizer, tensors: dict[str, Tensor], js: dict, prefix: str = "optim"
) -> None:
    """Inverse of ``optimizer_state``; CheckpointError when the parameter groups do not match."""
    state: dict[int, dict[str, Any]] = {}
    p = prefix + "/state/"
    for k, v in tensors.items():
        if k.startswith(p):
            pid, key = k[len(p) :].split("/", 1)
            state.setdefault(int(pid), {})[key] = v
    for pid, sc in js.get("scalars", {}).items():
        state.setdefault(int(pid), {}).update(sc)
    groups = js["param_groups"]
    own = opt.state_dict()["param_groups"]
    if len(groups) != len(own) or any(
        len(a["params"]) != len(b["params"]) for a, b in zip(groups, own)
    ):
        raise CheckpointError(
            "checkpoint optimizer has parameter groups of sizes "
            f"{[len(g['params']) for g in groups]}, this model's optimizer "
            f"{[len(g['params']) for g in own]}"
        )
    # implementation switches are this optimizer's own (a run saved with fused Adam on one
    # device resumes on a device without it), the hyper-parameters are the checkpoint's
    impl = ("fused", "foreach", "capturable", "differentiable")
    groups = [
        {**g, **{k: o[k] for k in impl if k in o}} for g, o in zip(groups, own)
    ]
    try:
        opt.load_state_dict({"state": state, "param_groups": groups})
    except (ValueError, KeyError, RuntimeError) as e:
        raise CheckpointError(f"checkpoint optimizer state does not match: {e}") from e


def rng_state(prefix: str = "rng") -> tuple[dict[str, Tensor], dict[str, Any]]:
    """Python, NumPy (global) and torch (CPU + CUDA) RNG states as (tensors, JSON)."""
    tensors = {f"{prefix}/torch_cpu": torch.get_rng_state()}
    if torch.cuda.is_available():
        for i, s in enumerate(torch.cuda.get_rng_state_all()):
            tensors[f"{prefix}/torch_cuda_{i}"] = s
    py = random.getstate()
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    js = {
        "python": [py[0], list(py[1]), py[2]],
        "numpy": [kind, keys.tolist(), int(pos), int(has_gauss), float(cached)],
    }
    return tensors, js


def restore_rng_state(tensors: dict[str, Tensor], js: dict[str, Any], prefix: str = "rng") -> None:
    """Inverse of ``rng_state`` (CUDA states restored only when the same devices exist)."""
    random.setstate((js["python"][0], tuple(js["python"][1]), js["python"][2]))
    kind, keys, pos, has_gauss, cached = js["numpy"]
    np.random.set_state((kind, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(tensors[f"{prefix}/torch_cpu"])
    cuda = [tensors[k] for k in sorted(tensors) if k.startswith(f"{prefix}/torch_cuda_")]
    if cuda and torch.cuda.is_available() and len(cuda) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(cuda)
