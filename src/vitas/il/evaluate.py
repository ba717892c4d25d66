"""``vitas eval-il RUN``: success rate of a trained Diffusion Policy in simulation.

  vitas eval-il runs/stack__dp-vitas__s1__20261213-012345 --episodes 50
  vitas eval-il RUN --checkpoint RUN/checkpoints/step_0000002000 --inference ddpm
  vitas eval-il RUN --env-options max_episode_steps=200 noise=0.05

Action chunking as in DP: the policy sees the last n_obs_steps observations (the first one
repeated at the start of an episode), predicts a horizon of actions and executes
n_action_steps of them (steps To-1 .. To-1+Na) before it is queried again. An episode
succeeds when ``info["is_success"]`` is true at any step. Reports the success rate with a
Wilson 95% confidence interval (``vitas.stats``); writes ``RUN/eval_il.json``; ``--video-dir D``
also writes the head camera of the first successful and the first failed episode to
``D/success.gif`` and ``D/failure.gif`` (4x enlarged). Evaluation seeds
start at ``--seed`` (default 100000, away from the collection seeds 0, 1, ...). The EMA weights
are evaluated unless ``--no-ema``. The env is made with the task options recorded at training
(those of the demos, then train-il's ``--env-options``), updated by ``--env-options``.
"""

from __future__ import annotations

import json
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import torch
import tyro
from tqdm import tqdm

from vitas import envs
from vitas.checkpoint import atomic_write_text, latest_checkpoint, read_checkpoint_meta
from vitas.config import check_int, parse_cli, parse_kv, run_command
from vitas.device import pick_device
from vitas.envs.registry import pinned_options
from vitas.il.collect import EXTRA_CAMERAS, CameraRig
from vitas.il.policy import POLICY_KIND, DiffusionPolicy, load_policy
from vitas.runs import write_video
from vitas.stats import wilson_interval

PROG = "vitas eval-il"


@dataclass
class EvalILConfig:
    """Evaluate a Diffusion Policy run in simulation (success rate with a 95% Wilson interval)."""

    run: Annotated[str, tyro.conf.Positional]
    """run folder (its newest checkpoint) or a checkpoint path"""
    checkpoint: str | None = None
    """a specific checkpoint (RUN/checkpoints/step_<N>) instead of the newest"""
    episodes: int = 50
    """evaluation episodes"""
    seed: int = 100000
    """reset seed of the first episode (then +1 per episode)"""
    inference: Literal["ddim", "ddpm"] | None = None
    """sampler (default: the policy's)"""
    num_inference_steps: int | None = None
    """DDIM denoising steps (default: the policy's)"""
    ddim_eta: float | None = None
    """DDIM's eta (default: the policy's; 0 deterministic, 1 DDPM-level noise per step)"""
    task: str | None = None
    """task (default: the one trained on)"""
    env_options: tuple[str, ...] = ()
    """task options as key=value over the recorded ones (e.g. max_episode_steps=200)"""
    ema: bool = True
    """evaluate the EMA weights (--no-ema: the raw weights)"""
    device: str = "cpu"
    """torch device: cpu, auto, cuda, cuda:N, mps"""
    torch_threads: int = 1
    """torch CPU threads (1: batch-1 inference gains nothing from more, and oversubscribed
    threads on a shared CPU are 10x slower; 0 = torch default)"""
    video_dir: str | None = None
    """write the first successful and the first failed episode (head camera) to
    VIDEO_DIR/success.gif and VIDEO_DIR/failure.gif"""
    out: str | None = None
    """write the report here (default: RUN/eval_il.json; give one per process when several
    evaluations of one run go at once, e.g. episode ranges split over cores)"""

    def __post_init__(self) -> None:
        check_int("episodes", self.episodes, lo=1)
        check_int("torch_threads", self.torch_threads, lo=0)
        if self.num_inference_steps is not None:
            check_int("num_inference_steps", self.num_inference_steps, lo=1)
        if self.ddim_eta is not None and not 0.0 <= self.ddim_eta <= 1.0:
            raise ValueError(f"ddim_eta={self.ddim_eta!r} is invalid; allowed: a number in [0, 1]")
        self.env_options = tuple(self.env_options)
        parse_kv(self.env_options, "env_options")


def rollout(
    env: Any, policy: DiffusionPolicy, seed: int, max_steps: int, rig: Any = None,
    generator: torch.Generator | None = None, frames: list[np.ndarray] | None = None,
    **predict_kw: Any,
) -> dict[str, Any]:
    """One episode with action chunking; returns {"success", "steps", "inference_ms"}.

    ``frames``: when given, the head camera (``obs["rgb"]``, uint8 [H, W, 3]) of every step is
    appended to it, the reset frame first."""
    cfg = policy.config
    obs, info = env.reset(seed=seed)
    keys = policy.obs_keys
    if frames is not None:
        frames.append(obs["rgb"])

    def frame(o: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        f = dict(o)
        if rig is not None:
            f.update(rig.render())
        return {k: f[k] for k in keys}

    hist: deque = deque([frame(obs)] * cfg.n_obs_steps, maxlen=cfg.n_obs_steps)
    success, steps, times = bool(info.get("is_success", False)), 0, []
    done = False
    while not (done or success) and steps < max_steps:
        batch = {k: torch.from_numpy(np.stack([h[k] for h in hist]))[None] for k in keys}
        t0 = time.perf_counter()
        actions = policy.predict_action(batch, generator=generator, **predict_kw)[0].cpu().numpy()
        times.append((time.perf_counter() - t0) * 1e3)
        for a in actions:
            obs, _, terminated, truncated, info = env.step(policy.env_action(a, obs.get("proprio")))
            steps += 1
            hist.append(frame(obs))
            if frames is not None:
                frames.append(obs["rgb"])
            success = success or bool(info["is_success"])
            done = terminated or truncated
            if done or success or steps >= max_steps:
                break
    return {"success": success, "steps": steps, "inference_ms": float(np.mean(times)) if times else 0.0}


def evaluate(
    checkpoint: Path, episodes: int, seed: int = 100000, use_ema: bool = True,
    env_options: dict[str, Any] | None = None, task: str | None = None,
    device: str | torch.device = "cpu", video_dir: str | Path | None = None, **predict_kw: Any,
) -> dict[str, Any]:
    """Success rate of the policy in ``checkpoint`` over ``episodes`` episodes (``video_dir``:
    GIFs of the first successful and the first failed episode, see the module docstring)."""
    meta = read_checkpoint_meta(checkpoint, kind=POLICY_KIND)["meta"]
    policy = load_policy(str(checkpoint), use_ema=use_ema, device=device)
    task = task or meta.get("task")
    if not task:
        raise ValueError(f"{checkpoint} records no task; pass --task")
    opts = {**meta.get("env_options", {}), **(env_options or {})}
    if isinstance(meta.get("task_options"), dict) and task == meta.get("task"):
        # the task as trained: recorded options whose default has changed since are pinned
        opts = {**pinned_options(task, meta["task_options"], opts), **opts}
    steps_cap = int(opts.get("max_episode_steps", 300))
    env = envs.make(task, **opts)
    extra = {k: EXTRA_CAMERAS[k] for k in policy.obs_keys if k in EXTRA_CAMERAS}
    rig = CameraRig(env, extra, policy.shapes.image_size) if extra else None
    gen = torch.Generator(device=policy.device).manual_seed(seed)
    results: list[dict[str, Any]] = []
    videos: dict[str, str] = {}
    try:
        for i in tqdm(range(episodes), desc=f"eval {task}", unit="ep", disable=not sys.stderr.isatty()):
            want = video_dir is not None and not {"success", "failure"} <= set(videos)
            frames: list[np.ndarray] | None = [] if want else None
            r = rollout(env, policy, seed + i, steps_cap, rig, gen, frames, **predict_kw)
            results.append(r)
            name = "success" if r["success"] else "failure"
            if frames and name not in videos:
                big = [np.repeat(np.repeat(f, 4, axis=0), 4, axis=1) for f in frames]
                videos[name] = str(write_video(Path(video_dir) / f"{name}.gif", big))  # type: ignore[arg-type]
                videos[f"{name}_seed"] = str(seed + i)
    finally:
        if rig is not None:
            rig.close()
        env.close()
    k = sum(r["success"] for r in results)
    lo, hi = wilson_interval(k, episodes)
    sampler = predict_kw.get("inference", policy.config.inference)
    return {
        "task": task, "method": policy.config.method, "method_options": policy.config.method_options,
        "checkpoint": str(checkpoint), "update": meta.get("update"), "ema": use_ema,
        "episodes": episodes, "successes": k, "success_rate": k / episodes, "ci95": [lo, hi],
        "seed": seed, "env_options": opts,
        "mean_steps": float(np.mean([r["steps"] for r in results])),
        "inference_ms_per_chunk": float(np.mean([r["inference_ms"] for r in results])),
        "inference": sampler,
        "num_inference_steps": (policy.config.num_train_timesteps if sampler == "ddpm"
                                else predict_kw.get("num_inference_steps", policy.config.num_inference_steps)),
        **({"ddim_eta": predict_kw.get("ddim_eta", policy.config.ddim_eta)} if sampler == "ddim" else {}),
        **({"videos": videos} if video_dir is not None else {}),
    }


def run_eval(cfg: EvalILConfig) -> dict[str, Any]:
    """Resolve the checkpoint, evaluate, write eval_il.json next to the run; returns the report."""
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    run = Path(cfg.run)
    if cfg.checkpoint:
        ckpt = Path(cfg.checkpoint)
    elif (run / "checkpoints").is_dir():
        found = latest_checkpoint(run / "checkpoints", kind=POLICY_KIND)
        if found is None:
            raise ValueError(f"no valid checkpoint in {run / 'checkpoints'}")
        ckpt = found
    else:
        ckpt = run
    kw: dict[str, Any] = {}
    if cfg.inference:
        kw["inference"] = cfg.inference
    if cfg.num_inference_steps:
        kw["num_inference_steps"] = cfg.num_inference_steps
    if cfg.ddim_eta is not None:
        kw["ddim_eta"] = cfg.ddim_eta
    report = evaluate(ckpt, cfg.episodes, cfg.seed, cfg.ema, parse_kv(cfg.env_options, "env_options"),
                      cfg.task, pick_device(cfg.device), cfg.video_dir, **kw)
    out = Path(cfg.out) if cfg.out else (run if (run / "checkpoints").is_dir() else ckpt.parent) / "eval_il.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(report, indent=2))
    return report


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        cfg = parse_cli(EvalILConfig, argv, prog=PROG, description=__doc__.split("\n")[0])
        report = run_eval(cfg)
        print(json.dumps(report))
        lo, hi = report["ci95"]
        name = report["method"] if report["method"].startswith("dp-") else f"dp-{report['method']}"
        print(f"{PROG}: {report['task']} {name}: success "
              f"{report['success_rate']:.0%} ({report['successes']}/{report['episodes']}), "
              f"95% CI [{lo:.2f}, {hi:.2f}]")
        return 0

    return run_command(PROG, body)
