"""Demonstration storage (zarr, Diffusion-Policy episode layout) and the training Dataset.

On disk (a zarr v2-format group, readable with zarr-python 2 and 3; schema in docs/data.md)::

  demos.zarr/
    .zattrs                  {"vitas_demo": {"version": 1, "task", "env_options", "keys": {...}}}
    data/<key>               every episode's steps concatenated on axis 0 (chunked, Blosc-zstd)
    meta/episode_ends        int64 [E]: end index (exclusive) of each episode in data/*
    meta/episode_seeds       int64 [>= E]: the reset seed of each episode

Crash safety: ``DemoWriter.add_episode`` first appends the episode's rows to every data/<key>
array, then its seed, and only then commits it by appending its end to meta/episode_ends (every
zarr file write is itself atomic: a temp file + rename). Readers trust meta/episode_ends only:
rows past its last entry (an episode being written when the process died) are ignored, and a
trailing 0 in meta/episode_ends (the array grown but the new entry not yet written) marks an
uncommitted episode and is dropped. A process killed at any moment therefore leaves every
completed episode readable; reopening with ``DemoWriter(path, ..., mode="a")`` trims the debris
and continues.

``open_demos`` validates on load: missing keys, wrong dtypes or per-step shapes, episodes of
length 0, non-finite values raise ``DemoDataError`` (a ValueError) naming the key and episode.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vitas.il.actions import to_policy_actions

FORMAT_VERSION = 1
# Per-step layout of every key vitas writes: (dtype, rank of one step, description)
KEY_SCHEMA: dict[str, tuple[str, int, str]] = {
    "rgb": ("uint8", 3, "head camera [H, W, 3] (the env observation 'rgb')"),
    "rgb_wrist": ("uint8", 3, "wrist camera [H, W, 3] (robot0_eye_in_hand)"),
    "rgb_side": ("uint8", 3, "side camera [H, W, 3]"),
    "tactile": ("float32", 3, "tactile maps [P*C, 32, 32], symlog-processed, pad-major"),
    "proprio": ("float32", 1, "proprioception [D]"),
    "action": ("float32", 1, "action applied after this step's observation [A], in [-1, 1]"),
}
IMAGE_KEYS = ("rgb", "rgb_wrist", "rgb_side")


class DemoDataError(ValueError):
    """A demonstration file is missing, malformed or inconsistent."""


def _zarr():
    import zarr

    return zarr


def _compressor():
    import numcodecs

    return numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.BITSHUFFLE)


def check_step_schema(key: str, step_shape: tuple[int, ...], dtype: Any, where: str) -> None:
    """Raise DemoDataError when ``key``'s per-step shape / dtype break the vitas conventions."""
    if key not in KEY_SCHEMA:
        return  # extra keys are allowed and not checked
    want_dtype, rank, desc = KEY_SCHEMA[key]
    if np.dtype(dtype) != np.dtype(want_dtype):
        raise DemoDataError(f"{where}: key {key!r} has dtype {np.dtype(dtype)}, expected {want_dtype} ({desc})")
    if len(step_shape) != rank or any(int(d) < 1 for d in step_shape):
        raise DemoDataError(f"{where}: key {key!r} has per-step shape {tuple(step_shape)}, expected {desc}")
    if key in IMAGE_KEYS and step_shape[-1] != 3:
        raise DemoDataError(f"{where}: key {key!r} has per-step shape {tuple(step_shape)}, expected {desc}")


# ---------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------
class DemoWriter:
    """Append episodes to a demos.zarr folder, crash-safely (see the module docstring).

    Args:
        path: folder of the zarr group (created).
        schema: key -> (per-step shape, dtype) of every array to store.
        attrs: JSON metadata (task, env options, cameras...) stored under attrs["vitas_demo"].
        chunk_steps: steps per chunk along axis 0.
        mode: "w" new file (refuses a non-empty existing folder), "a" append to an existing one
            (its schema must match; uncommitted rows are trimmed first).
    """

    def __init__(
        self, path: str | Path, schema: dict[str, tuple[tuple[int, ...], Any]],
        attrs: dict[str, Any] | None = None, chunk_steps: int = 64, mode: str = "w",
    ) -> None:
        zarr = _zarr()
        if mode not in ("w", "a"):
            raise ValueError(f"mode={mode!r} is invalid; allowed: 'w', 'a'")
        if chunk_steps < 1:
            raise ValueError(f"chunk_steps={chunk_steps} is invalid; allowed: an int >= 1")
        if "action" not in schema:
            raise ValueError(f"schema must contain 'action', got keys {sorted(schema)}")
        self.path = Path(path)
        self.schema = {k: (tuple(int(d) for d in s), np.dtype(t)) for k, (s, t) in schema.items()}
        for k, (s, t) in self.schema.items():
            check_step_schema(k, s, t, f"DemoWriter schema for {self.path}")
        if mode == "w":
            if self.path.exists() and any(self.path.iterdir()):
                raise ValueError(f"out={str(self.path)!r} exists and is not empty; use mode='a' to append")
            root = zarr.open_group(str(self.path), mode="w", zarr_format=2)
            data = root.create_group("data")
            for k, (s, t) in self.schema.items():
                data.create_array(
                    k, shape=(0, *s), chunks=(chunk_steps, *s), dtype=t, compressors=_compressor(),
                )
            meta = root.create_group("meta")
            meta.create_array("episode_ends", shape=(0,), chunks=(4096,), dtype="int64", fill_value=0)
            meta.create_array("episode_seeds", shape=(0,), chunks=(4096,), dtype="int64", fill_value=-1)
            info = {"version": FORMAT_VERSION, **(attrs or {}),
                    "keys": {k: {"shape": list(s), "dtype": str(t)} for k, (s, t) in self.schema.items()}}
            root.attrs["vitas_demo"] = info
        else:
            buf = open_demos(self.path, validate_values=False)
            have = {k: (tuple(buf.root["data"][k].shape[1:]), np.dtype(buf.root["data"][k].dtype))
                    for k in buf.keys}
            if have != self.schema:
                raise ValueError(f"cannot append to {self.path}: its schema {have} differs from {self.schema}")
            root = zarr.open_group(str(self.path), mode="a", zarr_format=2)
            self._trim(root, buf.n_episodes, buf.n_steps)
        self.root = root

    @staticmethod
    def _trim(root: Any, n_episodes: int, n_steps: int) -> None:
        """Drop uncommitted debris: data rows past the last end, trailing 0s in episode_ends."""
        ends = root["meta/episode_ends"]
        if ends.shape[0] != n_episodes:
            ends.resize((n_episodes,))
        seeds = root["meta/episode_seeds"]
        if seeds.shape[0] > n_episodes:
            seeds.resize((n_episodes,))
        for k in root["data"].array_keys():
            a = root["data"][k]
            if a.shape[0] != n_steps:
                a.resize((n_steps, *a.shape[1:]))

    @property
    def n_episodes(self) -> int:
        return int(self.root["meta/episode_ends"].shape[0])

    def add_episode(self, episode: dict[str, np.ndarray], seed: int = -1) -> int:
        """Append one episode (key -> [T, *step shape]); returns its index. Commit = its end."""
        missing = sorted(set(self.schema) - set(episode))
        extra = sorted(set(episode) - set(self.schema))
        if missing or extra:
            raise ValueError(f"episode keys differ from the schema: missing {missing}, unexpected {extra}")
        lengths = {k: len(v) for k, v in episode.items()}
        t = lengths["action"]
        if t == 0 or len(set(lengths.values())) != 1:
            raise ValueError(f"episode arrays must share one length >= 1, got {lengths}")
        ends = self.root["meta/episode_ends"]
        start = int(ends[-1]) if ends.shape[0] else 0
        for k, (s, dt) in self.schema.items():
            x = np.asarray(episode[k])
            if tuple(x.shape[1:]) != s:
                raise ValueError(f"episode[{k!r}] has per-step shape {tuple(x.shape[1:])}, schema {s}")
            a = self.root["data"][k]
            a.resize((start + t, *s))
            a[start : start + t] = x.astype(dt, copy=False)
        n = ends.shape[0]
        seeds = self.root["meta/episode_seeds"]
        seeds.resize((n + 1,))
        seeds[n] = int(seed)
        ends.resize((n + 1,))  # commit: the episode exists once this entry holds its end
        ends[n] = start + t
        return n


# ---------------------------------------------------------------------------------------------
# reading + validation
# ---------------------------------------------------------------------------------------------
@dataclass
class DemoBuffer:
    """A validated, opened demos.zarr. Arrays are read lazily from disk."""

    path: Path
    root: Any
    episode_ends: np.ndarray  # int64 [E], committed episodes only
    attrs: dict[str, Any]

    @property
    def keys(self) -> list[str]:
        return sorted(self.root["data"].array_keys())

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def n_steps(self) -> int:
        return int(self.episode_ends[-1]) if len(self.episode_ends) else 0

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(np.concatenate([[0], self.episode_ends]))

    @property
    def episode_seeds(self) -> np.ndarray:
        return np.asarray(self.root["meta/episode_seeds"][: self.n_episodes])

    def step_shape(self, key: str) -> tuple[int, ...]:
        return tuple(int(d) for d in self.root["data"][key].shape[1:])

    def array(self, key: str) -> np.ndarray:
        """All committed steps of ``key`` in memory, [n_steps, *step shape]."""
        if key not in self.keys:
            raise DemoDataError(f"{self.path}: no key {key!r} (has {self.keys})")
        return np.asarray(self.root["data"][key][: self.n_steps])

    def episode(self, i: int, keys: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        if not 0 <= i < self.n_episodes:
            raise IndexError(f"episode {i} out of range 0..{self.n_episodes - 1}")
        s = int(self.episode_ends[i - 1]) if i else 0
        e = int(self.episode_ends[i])
        return {k: np.asarray(self.root["data"][k][s:e]) for k in (keys or self.keys)}


def open_demos(
    path: str | Path, require: Iterable[str] = ("action",), validate_values: bool = True,
) -> DemoBuffer:
    """Open and validate a demos.zarr folder.

    Checks: the group, ``data/`` and ``meta/episode_ends`` exist; every key in ``require`` is
    present; every vitas key has its dtype and per-step shape (``KEY_SCHEMA``) and at least
    ``episode_ends[-1]`` rows; episode ends are strictly increasing (no length-0 episode); with
    ``validate_values``, float keys are finite and actions lie in [-1, 1], per episode.
    Raises DemoDataError naming the path, key and episode.
    """
    zarr = _zarr()
    p = Path(path)
    if not p.exists():
        raise DemoDataError(f"demos={str(p)!r} does not exist")
    try:
        root = zarr.open_group(str(p), mode="r")
    except Exception as e:  # zarr raises several types for a folder that is not a group
        raise DemoDataError(f"demos={str(p)!r} is not a zarr group: {e}") from e
    groups = set(root.group_keys())
    for g in ("data", "meta"):
        if g not in groups:
            raise DemoDataError(f"{p}: missing group {g!r} (a Diffusion-Policy layout has data/ and meta/)")
    if "episode_ends" not in set(root["meta"].array_keys()):
        raise DemoDataError(f"{p}: missing array 'meta/episode_ends'")
    ends = np.asarray(root["meta/episode_ends"][:], dtype=np.int64)
    # A trailing 0 after real entries is an episode whose commit was interrupted (module doc).
    n = len(ends)
    while n > 1 and ends[n - 1] == 0 and ends[n - 2] > 0:
        n -= 1
    if n < len(ends):
        warnings.warn(f"{p}: dropping {len(ends) - n} uncommitted episode(s) (interrupted write)", stacklevel=2)
        ends = ends[:n]
    starts = np.concatenate([[0], ends[:-1]])
    lengths = ends - starts
    bad = np.flatnonzero(lengths <= 0)
    if len(bad):
        i = int(bad[0])
        raise DemoDataError(
            f"{p}: episode {i} has length {int(lengths[i])} (meta/episode_ends[{i}]={int(ends[i])}, "
            f"previous end {int(starts[i])}); every episode needs >= 1 step"
        )
    keys = sorted(root["data"].array_keys())
    for k in require:
        if k not in keys:
            raise DemoDataError(f"{p}: missing key 'data/{k}' (has {keys})")
    n_steps = int(ends[-1]) if len(ends) else 0
    for k in keys:
        a = root["data"][k]
        check_step_schema(k, tuple(a.shape[1:]), a.dtype, str(p))
        if a.shape[0] < n_steps:
            e = int(np.searchsorted(ends, a.shape[0], side="left"))
            raise DemoDataError(
                f"{p}: key 'data/{k}' has {a.shape[0]} rows but meta/episode_ends needs {n_steps}; "
                f"episode {e} (steps {int(starts[e])}..{int(ends[e])}) is truncated"
            )
    img = {k: tuple(root["data"][k].shape[1:]) for k in keys if k in IMAGE_KEYS}
    if len(set(img.values())) > 1:
        raise DemoDataError(f"{p}: camera frames differ in shape: {img}")
    attrs = dict(root.attrs.get("vitas_demo", {}))
    if validate_values:
        for k in keys:
            if not np.issubdtype(root["data"][k].dtype, np.floating):
                continue
            for i, (s, e) in enumerate(zip(starts, ends)):
                x = np.asarray(root["data"][k][int(s) : int(e)])
                if not np.isfinite(x).all():
                    raise DemoDataError(f"{p}: episode {i}, key {k!r}: contains NaN or inf values")
                if k == "action" and np.abs(x).max() > 1.0 + 1e-5:
                    raise DemoDataError(
                        f"{p}: episode {i}, key 'action': values up to {np.abs(x).max():.3f} "
                        "outside the action space [-1, 1]"
                    )
    return DemoBuffer(p, root, ends, attrs)


# ---------------------------------------------------------------------------------------------
# the training Dataset
# ---------------------------------------------------------------------------------------------
def sequence_starts(lengths: np.ndarray, horizon: int, pad_before: int, pad_after: int) -> np.ndarray:
    """[N, 2] (episode, start) of every training window (Diffusion Policy's SequenceSampler).

    Window steps are ``start .. start + horizon - 1`` of the episode; ``start`` runs from
    ``-pad_before`` to ``L - horizon + pad_after`` (at least one window per episode); steps
    outside 0..L-1 are filled with the episode's first / last step (edge padding).
    """
    out = []
    for ep, n in enumerate(lengths):
        lo, hi = -pad_before, max(int(n) - horizon + pad_after, -pad_before)
        out += [(ep, s) for s in range(lo, hi + 1)]
    return np.asarray(out, dtype=np.int64).reshape(-1, 2)


def epoch_order(
    index: np.ndarray, rng: np.random.Generator, segment_length: int = 0
) -> np.ndarray:
    """The order of one epoch over the windows ``index`` ([N, 2] (episode, start), sorted by
    episode then start, as ``sequence_starts`` returns them).

    ``segment_length`` 0: a random permutation. L > 0 (the time-contrastive ablation,
    ``Method.minibatch_segment``): runs of L consecutive windows of one episode, shuffled and
    concatenated, so that a batch holds each window's temporal neighbours.
    """
    n = len(index)
    if segment_length <= 0:
        return rng.permutation(n)
    ep = index[:, 0]
    cut = np.flatnonzero(np.diff(ep)) + 1  # where a new episode starts
    segs = [
        run[s : s + segment_length]
        for run in np.split(np.arange(n), cut)
        for s in range(0, len(run), segment_length)
    ]
    return np.concatenate([segs[i] for i in rng.permutation(len(segs))])


class DemoSequenceDataset(torch.utils.data.Dataset):
    """(observation window, action sequence) samples from a DemoBuffer, held in memory.

    Sample: {"obs": {key: [To, *step]}, "action": [Tp, A], "episode": int, "t": int}, where
    obs covers steps s .. s+To-1 and actions steps s .. s+Tp-1 (edge-padded; To = n_obs_steps,
    Tp = horizon, pad_before = To - 1, pad_after = n_action_steps - 1, as in DP).
    ``episodes`` selects a subset (e.g. a validation split). ``action_mode`` ("delta" or
    "abs_pos", ``vitas.il.actions``): "abs_pos" turns the demonstrated actions into position
    setpoints with each step's own proprio (then "proprio" must be in the demos).
    """

    def __init__(
        self, buffer: DemoBuffer, obs_keys: Iterable[str], horizon: int = 16, n_obs_steps: int = 2,
        n_action_steps: int = 8, episodes: Iterable[int] | None = None,
        action_mode: str = "delta",
    ) -> None:
        self.obs_keys = tuple(obs_keys)
        need = ("proprio",) if action_mode == "abs_pos" else ()
        for k in (*self.obs_keys, "action", *need):
            if k not in buffer.keys:
                raise DemoDataError(f"{buffer.path}: key {k!r} needed by the policy is missing (has {buffer.keys})")
        self.horizon, self.n_obs_steps = horizon, n_obs_steps
        eps = list(range(buffer.n_episodes)) if episodes is None else sorted({int(e) for e in episodes})
        if not eps:
            raise ValueError("episodes selects no episode")
        ends, lens = buffer.episode_ends, buffer.episode_lengths
        self.ep_start = (ends - lens)[eps]
        self.ep_len = lens[eps]
        self.ep_ids = np.asarray(eps)
        rows = np.concatenate([np.arange(s, s + n) for s, n in zip(self.ep_start, self.ep_len)])
        self.data = {k: buffer.array(k)[rows] for k in (*self.obs_keys, "action")}
        proprio = None
        if need:  # read once: reuse the observation's copy when proprio is also an input
            proprio = self.data["proprio"] if "proprio" in self.data else buffer.array("proprio")[rows]
        self.data["action"] = to_policy_actions(self.data["action"], proprio, action_mode)
        self.ep_offset = np.concatenate([[0], np.cumsum(self.ep_len)[:-1]])  # in self.data rows
        self.index = sequence_starts(self.ep_len, horizon, n_obs_steps - 1, n_action_steps - 1)

    def __len__(self) -> int:
        return len(self.index)

    def _rows(self, ep: int, start: int, n: int) -> np.ndarray:
        steps = np.clip(np.arange(start, start + n), 0, self.ep_len[ep] - 1)
        return self.ep_offset[ep] + steps

    def __getitem__(self, i: int) -> dict[str, Any]:
        ep, s = (int(x) for x in self.index[i])
        obs_rows = self._rows(ep, s, self.n_obs_steps)
        act_rows = self._rows(ep, s, self.horizon)
        return {
            "obs": {k: torch.from_numpy(self.data[k][obs_rows]) for k in self.obs_keys},
            "action": torch.from_numpy(self.data["action"][act_rows]),
            "episode": int(self.ep_ids[ep]),
            "t": int(s + self.n_obs_steps - 1),  # the current step of the window
        }

    def normalizer_data(self) -> dict[str, np.ndarray]:
        """Per-step arrays for ``DiffusionPolicy.fit_normalizer`` (only the float keys)."""
        return {k: v for k, v in self.data.items() if v.dtype != np.uint8}
