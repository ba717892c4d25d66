"""Write a simulated teleoperation recording in the vitas recording layout (docs/robot.md).

The scripted expert of a task (default stack, tactile_model=real16) plays the operator.
The sim steps at the 20 Hz control rate; each stream is written with its own rate and jittered
host timestamps, as a real rig would log them: camera 15 Hz, tactile 50 Hz (raw counts = the
sim's force per taxel x REAL16_COUNTS_PER_NEWTON + a per-taxel offset + noise), state 40 Hz,
actions at 20 Hz 4 ms after each observation. Usage::

  python scripts/make_sim_recording.py OUT_DIR [--episodes 2] [--task stack] [--video]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from vitas.envs import make, make_expert
from vitas.envs.tactile import REAL16_COUNTS_PER_NEWTON
from vitas.robot.recording import write_session, write_stream

CONTROL_HZ = 20.0
RATES = {"camera": 15.0, "tactile": 50.0, "state": 40.0}
WARMUP_S = 0.8  # the tactile pads log alone for this long first (>= 30 frames for the baseline)


def stream_times(rng: np.random.Generator, t0: float, t1: float, hz: float) -> np.ndarray:
    t = t0 + np.arange(int((t1 - t0) * hz) + 1) / hz
    return np.sort(t + rng.uniform(-0.1, 0.1, len(t)) / hz)


def reader_and_data(env):
    """The env's TactileReader and MjData (vitas tasks: reader/data; robosuite ones: _reader/_data)."""
    u = env.unwrapped
    return getattr(u, "reader", None) or u._reader, getattr(u, "data", None) or u._data


def record_episode(env, expert, seed: int, max_steps: int, rng: np.random.Generator) -> dict:
    obs, _ = env.reset(seed=seed)
    expert.reset()
    rgb, raw, state, act = [], [], [], []
    for _ in range(max_steps):
        rgb.append(obs["rgb"])
        reader, data = reader_and_data(env)
        raw.append(reader.read_raw(data))
        state.append(obs["proprio"])
        a = np.clip(expert(env), -1, 1).astype(np.float32)
        act.append(a)
        obs, _, term, trunc, info = env.step(a)
        if info.get("is_success") or term or trunc:
            break
    return {"rgb": np.stack(rgb), "raw": np.stack(raw), "state": np.stack(state), "act": np.stack(act)}


def write_episode(ep_dir: Path, sim: dict, rng: np.random.Generator, video: bool) -> None:
    n = len(sim["act"])
    t_ctrl = 100.0 + np.arange(n) / CONTROL_HZ  # sim step k is the world at t_ctrl[k]
    t_end = t_ctrl[-1] + 0.5 / CONTROL_HZ
    step_of = lambda t: np.clip(np.floor((t - t_ctrl[0]) * CONTROL_HZ + 1e-9).astype(int), 0, n - 1)
    tc = stream_times(rng, t_ctrl[0], t_end, RATES["camera"])
    write_stream(ep_dir, "camera", tc, sim["rgb"][step_of(tc)], video_fps=RATES["camera"] if video else None)
    tt = stream_times(rng, t_ctrl[0] - WARMUP_S, t_end, RATES["tactile"])
    p = sim["raw"].shape[1]
    offset = rng.integers(5, 40, (p, 16, 16))  # the real pads' rest reading
    for i, pad in enumerate(("left", "right")[:p]):
        force = sim["raw"][step_of(tt), i]
        counts = force * REAL16_COUNTS_PER_NEWTON + offset[i] + rng.normal(0, 1.5, force.shape)
        write_stream(ep_dir, f"tactile_{pad}", tt, np.clip(np.round(counts), 0, 65535).astype(np.uint16))
    ts = stream_times(rng, t_ctrl[0], t_end, RATES["state"])
    write_stream(ep_dir, "state", ts, sim["state"][step_of(ts)].astype(np.float32))
    write_stream(ep_dir, "action", t_ctrl + 0.004, sim["act"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("--task", default="stack")
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--max-steps", type=int, default=120)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--video", action="store_true", help="camera as video.mp4 instead of PNG files")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(sys.argv[1:] if argv is None else argv)
    rng = np.random.default_rng(a.seed)
    env = make(a.task, tactile_model="real16", image_size=a.image_size)
    expert = make_expert(a.task)
    try:
        pads = ["left", "right"][: reader_and_data(env)[0].shape[0]]
        write_session(a.out, a.task, pads, simulated=True)
        for e in range(a.episodes):
            sim = record_episode(env, expert, a.seed + e, a.max_steps, rng)
            ep_dir = a.out / f"episode_{e:04d}"
            write_episode(ep_dir, sim, rng, a.video)
            (ep_dir / "episode.json").write_text(f'{{"seed": {a.seed + e}}}')
            print(f"{ep_dir}: {len(sim['act'])} control steps")
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
