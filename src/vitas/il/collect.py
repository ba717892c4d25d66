"""``vitas collect``: scripted expert demonstrations -> demos.zarr (only successful episodes).

  vitas collect --task stack --episodes 50 --out demos/stack.zarr
  vitas collect --task stack --episodes 50 --out demos/stack.zarr --resume   # after a crash
  vitas collect --task stack --episodes 50 --out d.zarr --env-options image_size=96 noise=0.05

Per step it records the env observation (head camera ``rgb``, ``tactile``, ``proprio``), two
more cameras for the three-camera DP baselines (``rgb_wrist`` = robot0_eye_in_hand,
``rgb_side`` = sideview; rendered here from the env's MuJoCo model and data with the env's own
render settings, because the env returns one camera) and the expert's ``action``. An episode is
kept when ``info["is_success"]`` becomes true (recording stops at that step); failed attempts
are dropped and counted. The success rate (kept / attempted) is printed and stored in the
file's attributes. Writing is crash-safe (``vitas.il.data.DemoWriter``): ``--resume`` continues
an interrupted collection, keeping every completed episode.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from tqdm import tqdm

from vitas import envs
from vitas._gl import create_renderer, release_renderer
from vitas.config import check, check_int, parse_cli, parse_kv, run_command
from vitas.envs import EXPERT_MAX_STEPS, EXPERT_TASKS, make_expert  # task registry
from vitas.envs.registry import recorded_options
from vitas.il.data import DemoWriter, open_demos

EXTRA_CAMERAS = {"rgb_wrist": "robot0_eye_in_hand", "rgb_side": "sideview"}


class CameraRig:
    """Renders extra MuJoCo cameras of a vitas robosuite env: {key: uint8 [S, S, 3]}.

    Uses the env's model / data and the same settings as its head camera (visual geoms only,
    no shadows, reflections or sites).
    """

    def __init__(self, env: Any, cameras: dict[str, str], size: int) -> None:
        e = env.unwrapped
        self.model, self.data = e._model, e._data
        names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(self.model.ncam)]
        bad = {k: c for k, c in cameras.items() if c not in names}
        if bad:
            raise ValueError(f"cameras {bad} are not in the model; available: {names}")
        self.ids = {k: names.index(c) for k, c in cameras.items()}
        self.model.vis.quality.offsamples = 0
        self.renderer = create_renderer(self.model, size, size)  # tracked: released before exit
        flags = self.renderer.scene.flags
        for f in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                  mujoco.mjtRndFlag.mjRND_SKYBOX):
            flags[f] = False
        opt = mujoco.MjvOption()
        opt.geomgroup[:] = 0
        opt.geomgroup[1] = 1  # robosuite's visual geoms (as the env's camera)
        opt.sitegroup[:] = 0
        self.option = opt

    def render(self) -> dict[str, np.ndarray]:
        out = {}
        for k, cid in self.ids.items():
            self.renderer.update_scene(self.data, camera=cid, scene_option=self.option)
            out[k] = self.renderer.render().copy()
        return out

    def close(self) -> None:
        release_renderer(self.renderer)


def run_expert_episode(
    env: Any, expert: Any, seed: int, max_steps: int, rig: CameraRig | None = None,
) -> tuple[bool, dict[str, np.ndarray]]:
    """One expert episode from ``reset(seed)``; returns (success, per-step arrays)."""
    obs, info = env.reset(seed=seed)
    expert.reset()
    steps: dict[str, list[np.ndarray]] = {}
    success = False
    for _ in range(max_steps):
        rec = dict(obs)
        if rig is not None:
            rec.update(rig.render())
        action = expert(env)
        rec["action"] = np.clip(action, -1.0, 1.0).astype(np.float32)
        for k, v in rec.items():
            steps.setdefault(k, []).append(np.asarray(v))
        obs, _, terminated, truncated, info = env.step(action)
        if info["is_success"]:
            success = True
            break
        if terminated or truncated:
            break
    return success, {k: np.stack(v) for k, v in steps.items()}


PROG = "vitas collect"


def _head_camera(env: Any) -> str:
    """The name of the camera behind ``rgb`` (robosuite tasks record theirs; others: "rgb")."""
    return str(getattr(getattr(env.unwrapped, "options", None), "camera", "rgb"))


@dataclass
class CollectConfig:
    """Collect scripted expert demonstrations (only successful episodes are kept)."""

    task: str
    """task with a scripted expert"""
    episodes: int
    """successful episodes to keep (>= 1)"""
    out: str
    """output demos.zarr folder"""
    seed: int = 0
    """reset seed of the first attempt (then +1 per attempt)"""
    env_options: tuple[str, ...] = ()
    """task options as key=value (e.g. image_size=64 noise=0.05); max_episode_steps defaults to
    the expert's budget, image_size to 64"""
    max_attempts: int | None = None
    """give up after this many attempts (default 3 x episodes + 5)"""
    extra_cameras: bool = True
    """also record the wrist and side cameras (the DP baselines' encoders use them; ViTaS does not)"""
    resume: bool = False
    """append to an existing --out (after an interruption)"""

    def __post_init__(self) -> None:
        check(self.task in EXPERT_TASKS, "task", self.task, " | ".join(EXPERT_TASKS))
        check_int("episodes", self.episodes, lo=1)
        check(bool(self.out), "out", self.out, "a folder path")
        check_int("seed", self.seed, lo=0)
        if self.max_attempts is not None:
            check_int("max_attempts", self.max_attempts, lo=1)
        self.env_options = tuple(self.env_options)
        parse_kv(self.env_options, "env_options")

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The env options: image_size 64 and the expert's step budget, then ``env_options``."""
        return {"image_size": 64, "max_episode_steps": EXPERT_MAX_STEPS[self.task],
                **parse_kv(self.env_options, "env_options")}


def collect(args: CollectConfig) -> dict[str, Any]:
    env_options = args.env_kwargs
    max_steps = int(env_options["max_episode_steps"])
    env = envs.make(args.task, **env_options)
    size = int(env.observation_space["rgb"].shape[-2])  # the head camera's side
    rig = CameraRig(env, EXTRA_CAMERAS, size) if args.extra_cameras else None
    expert = make_expert(args.task)
    out = Path(args.out)
    done, attempts0 = 0, 0
    if args.resume and out.exists():
        buf = open_demos(out, validate_values=False)
        done = buf.n_episodes
        attempts0 = int(buf.attrs.get("collection", {}).get("attempts", done))
    writer: DemoWriter | None = None
    attempts, kept = attempts0, done
    max_attempts = args.max_attempts or 3 * args.episodes + 5
    t0 = time.time()
    bar = tqdm(total=args.episodes, initial=done, unit="demo", desc=f"collect {args.task}",
               disable=not sys.stderr.isatty())
    try:
        while kept < args.episodes and attempts < max_attempts:
            seed = args.seed + attempts
            ok, ep = run_expert_episode(env, expert, seed, max_steps, rig)
            attempts += 1
            if ok:
                if writer is None:
                    schema = {k: (v.shape[1:], v.dtype) for k, v in ep.items()}
                    attrs = {
                        "task": args.task, "env_options": env_options,
                        # every task option, defaults included: eval-il rebuilds this task even
                        # after a default changes (vitas.envs.registry.pinned_options)
                        "task_options": recorded_options(args.task, **env_options),
                        "cameras": {"rgb": _head_camera(env),
                                    **({} if rig is None else EXTRA_CAMERAS)},
                        "tactile_channels": int(getattr(env.unwrapped, "tactile_channels", 3)),
                        "expert": type(expert).__name__, "control_hz": 20,
                    }
                    mode = "a" if (args.resume and out.exists()) else "w"
                    writer = DemoWriter(out, schema, attrs=attrs, mode=mode)
                writer.add_episode(ep, seed=seed)
                kept += 1
                bar.update(1)
            if writer is not None:  # progress record (atomic attrs write)
                info = dict(writer.root.attrs["vitas_demo"])
                info["collection"] = {"attempts": attempts, "kept": kept,
                                      "success_rate": kept / max(attempts, 1)}
                writer.root.attrs["vitas_demo"] = info
            bar.set_postfix(attempts=attempts, success=f"{kept - done}/{attempts - attempts0}")
    finally:
        bar.close()
        if rig is not None:
            rig.close()
        env.close()
    n_new = attempts - attempts0
    report = {
        "task": args.task, "out": str(out), "kept": kept, "attempts": attempts,
        "success_rate": (kept - done) / max(n_new, 1), "seconds": round(time.time() - t0, 1),
    }
    return report


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        args = parse_cli(CollectConfig, argv, prog=PROG, description=__doc__.split("\n")[0])
        report = collect(args)
        print(json.dumps(report))
        print(f"{PROG}: {args.task}: expert success {report['success_rate']:.0%} "
              f"({report['kept']} demos kept in {report['out']}, {report['attempts']} attempts)")
        if report["kept"] < args.episodes:
            print(f"{PROG}: only {report['kept']}/{args.episodes} successful episodes "
                  f"within {report['attempts']} attempts", file=sys.stderr)
            return 1
        return 0

    return run_command(PROG, body, resume_hint="`vitas collect ... --resume` keeps every completed episode")
