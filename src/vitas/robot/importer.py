"""``vitas import-demos SRC --out DEMOS.zarr --rate HZ``: a teleoperation recording -> demos.zarr.

Every stream is resampled onto the control clock t_k = t0 + k / rate, k = 0..K-1, where t0 is
the latest first timestamp over the streams and the last t_k is at or before the earliest last
timestamp (so every stream has data at or before every t_k):

* camera, tactile: the last sample at or before t_k (causal: what the robot had seen at t_k);
* state: linear interpolation between the samples around t_k;
* action: zero-order hold over the control period: the last command issued before t_k + 1/rate
  (the command that drives the robot from step k to step k+1).

Tactile counts go through the real sensor pipeline: per pad a baseline = the per-taxel median of
the first 30 raw frames, then ``real16_normalise_counts`` (threshold 12, clip 100, divide by the
frame maximum or 60), the same function the simulated ``real16`` sensor uses. Every episode is
loaded and validated before anything is written; the store is written into a temporary folder
beside ``--out`` and renamed at the end, so a failure leaves nothing behind.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

from vitas.envs.tactile import real16_normalise_counts
from vitas.il.data import DemoWriter
from vitas.robot.recording import (
    BASELINE_FRAMES,
    DEFAULT_MAX_DROP,
    Episode,
    RecordingError,
    Session,
    load_episode,
    open_session,
)

PROG = "vitas import-demos"


def control_clock(episode: Episode, rate: float) -> np.ndarray:
    """The control-step times t_k of an episode (see the module docstring)."""
    t0 = max(float(s.t[0]) for s in episode.streams.values())
    t1 = min(float(s.t[-1]) for s in episode.streams.values())
    if t1 < t0:
        raise RecordingError(f"episode {episode.name!r}: the streams do not overlap in time "
                             f"(latest start {t0:.3f} s > earliest end {t1:.3f} s)")
    n = int(np.floor((t1 - t0) * rate + 1e-9)) + 1
    return t0 + np.arange(n) / rate


def last_before(t: np.ndarray, query: np.ndarray, strict: bool = False) -> np.ndarray:
    """Index of the last sample at (or, ``strict``, strictly) before each query time."""
    idx = np.searchsorted(t, query, side="left" if strict else "right") - 1
    if (idx < 0).any():
        raise ValueError("a query time precedes the first sample")
    return idx


def interp_linear(t: np.ndarray, x: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Per-column linear interpolation of x [N, D] at the query times (inside [t0, tN-1])."""
    x = np.asarray(x, np.float64)
    return np.stack([np.interp(query, t, x[:, j]) for j in range(x.shape[1])], axis=1)


def tactile_baseline(counts: np.ndarray, n: int = BASELINE_FRAMES) -> np.ndarray:
    """Per-taxel median of the first ``n`` raw frames [N, H, W] -> [H, W]."""
    return np.median(np.asarray(counts[:n], np.float64), axis=0)


def resample_episode(episode: Episode, pads: list[str], rate: float) -> dict[str, np.ndarray]:
    """An episode on the control clock as demo-store rows: rgb, tactile, proprio, action."""
    tk = control_clock(episode, rate)
    s = episode.streams
    rgb = s["camera"].data[last_before(s["camera"].t, tk)]
    tac = []
    for p in pads:
        st = s[f"tactile_{p}"]
        base = tactile_baseline(st.data)
        rows = st.data[last_before(st.t, tk)]
        tac.append(np.stack([real16_normalise_counts(r[None], base[None])[0] for r in rows]))
    proprio = interp_linear(s["state"].t, s["state"].data, tk)
    t_next = tk[0] + np.arange(1, len(tk) + 1) / rate  # t_{k+1}, computed as the clock itself
    act = s["action"].data[last_before(s["action"].t, t_next, strict=True)]
    return {
        "rgb": np.ascontiguousarray(rgb, np.uint8),
        "tactile": np.stack(tac, axis=1).astype(np.float32),  # [K, P, H, W], pad-major
        "proprio": proprio.astype(np.float32),
        "action": np.asarray(act, np.float32),
    }


def _check_consistent(rows: list[tuple[str, dict[str, np.ndarray]]]) -> None:
    first_name, first = rows[0]
    for name, ep in rows[1:]:
        for k, v in ep.items():
            if v.shape[1:] != first[k].shape[1:]:
                stream = {"rgb": "camera", "proprio": "state"}.get(k, k)
                raise RecordingError(f"episode {name!r}, stream {stream!r}: per-step shape "
                                     f"{v.shape[1:]} differs from episode {first_name!r}'s "
                                     f"{first[k].shape[1:]}")


def import_recording(src: str | Path, out: str | Path, rate: float,
                     max_drop: float = DEFAULT_MAX_DROP) -> dict[str, Any]:
    """Validate and resample every episode, then write ``out`` atomically. Returns a summary."""
    if rate <= 0:
        raise ValueError(f"rate={rate} is invalid; allowed: a number > 0 (Hz)")
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"out={str(out)!r} exists and is not empty")
    session: Session = open_session(src)
    rows = []
    for ep_dir in session.episodes:
        ep = load_episode(session, ep_dir, max_drop)
        rows.append((ep.name, resample_episode(ep, session.pads, rate), ep.meta))
    _check_consistent([(n, r) for n, r, _ in rows])
    first = rows[0][1]
    schema = {k: (tuple(v.shape[1:]), v.dtype) for k, v in first.items()}
    attrs = {
        "task": session.task, "env_options": {"image_size": int(first["rgb"].shape[1])},
        "tactile_channels": 1, "tactile_model": "real16", "pads": session.pads,
        "control_hz": float(rate), "source": {"recording": str(Path(src).resolve()),
                                              "episodes": [n for n, _, _ in rows]},
    }
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        w = DemoWriter(tmp, schema, attrs=attrs)
        for _, ep, meta in rows:
            w.add_episode(ep, seed=int(meta.get("seed", -1)))
        if out.exists():
            out.rmdir()  # empty (checked above)
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"episodes": len(rows), "steps": int(sum(len(r["action"]) for _, r, _ in rows)),
            "keys": {k: list(s) for k, (s, _) in schema.items()}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("src", metavar="SRC", help="recording session folder (docs/robot.md)")
    p.add_argument("--out", required=True, metavar="DEMOS.zarr", help="demo store to create")
    p.add_argument("--rate", required=True, type=float, metavar="HZ", help="control rate")
    p.add_argument("--max-drop", type=float, default=DEFAULT_MAX_DROP,
                   help="tolerated fraction of dropped frames per stream (default %(default)s)")
    a = p.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        s = import_recording(a.src, a.out, a.rate, a.max_drop)
    except (RecordingError, ValueError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    print(f"{PROG}: wrote {a.out}: {s['episodes']} episodes, {s['steps']} steps, keys {s['keys']}")
    return 0
