"""Measure the taxel pressures of a grasp, the figures behind docs/envs.md "Tactile scale".

    python scripts/measure_tactile_scale.py insertion-easy stack wipe

For each task: 150 steps of its scripted expert (random actions where it has none), then over
the lit taxels of every read (``TactileReader.read_raw``, newtons per taxel): the taxel area,
median / p90 / max pressure in kPa, the median reading in the pad32-pressure unit
(symlog(p / PRESSURE_REF)), and p90 of |shear| in kPa.
"""

from __future__ import annotations

import sys

import numpy as np

from vitas.envs import make_env
from vitas.envs.registry import expert_tasks, make_expert
from vitas.envs.tactile import PRESSURE_REF, symlog


def measure(task: str, steps: int = 150, seed: int = 0) -> str:
    env = make_env(task, frame_stack=1, seed=seed)
    u = env.unwrapped
    reader = getattr(u, "reader", None) or getattr(u, "_reader", None)
    if reader is None:
        return f"{task}: no TactileReader (zone touch sensors)"
    data = u.data if hasattr(u, "data") else u._data
    expert = make_expert(task) if task in expert_tasks() else None
    env.reset(seed=seed)
    if expert is not None:
        expert.reset()
    reads = []
    for _ in range(steps):
        if hasattr(u, "scripted_action"):
            a = u.scripted_action()
        elif expert is not None:
            a = expert(env)
        else:
            a = env.action_space.sample()
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
            if expert is not None:
                expert.reset()
        reads.append(reader.read_raw(data))
    env.close()
    raw = np.stack(reads)
    c = reader.channels
    pad = reader.pads[0]
    area = 4 * pad.half[0] * pad.half[1] / (pad.rows * pad.cols)
    normal = raw[:, ::c]
    lit = normal[normal > 0] / area / 1e3
    if lit.size == 0:
        return f"{task}: no contact in {steps} steps"
    line = (
        f"{task}: taxel {area * 1e6:.2f} mm^2, pressure median/p90/max "
        f"{np.median(lit):.1f}/{np.percentile(lit, 90):.1f}/{lit.max():.0f} kPa, "
        f"median pad32-pressure reading {float(symlog(np.median(lit) * 1e3 / PRESSURE_REF)):.2f}"
    )
    if c == 3:
        shear = np.abs(raw[:, 1::c])
        shear = shear[shear > 0] / area / 1e3
        line += f", |shear| p90 {np.percentile(shear, 90):.2f} kPa"
    return line


if __name__ == "__main__":
    for name in sys.argv[1:] or ["insertion-easy"]:
        print(measure(name), flush=True)
