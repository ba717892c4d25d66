"""``vitas eval-il RUN``: success rate of a trained Diffusion Policy in simulation.

  vitas eval-il runs/stack__dp-vitas__s1__20261213-012345 --episodes 50
  vitas eval-il RUN --checkpoint RUN/checkpoints/step_0000002000 --inference ddpm

Action chunking as in DP: the policy sees the last n_obs_steps observations (the first one
repeated at the start of an episode), predicts a horizon of actions and executes
n_action_steps of them (steps To-1 .. To-1+Na) before it is queried again. An episode
succeeds when ``info["is_success"]`` is true at any step. Reports the success rate with a
Wilson 95% confidence interval; writes ``RUN/eval_il.json``. Evaluation seeds start at
``--seed`` (default 100000, away from the collection seeds 0, 1, ...). The EMA weights are
evaluated unless ``--no-ema``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vitas.checkpoint import atomic_write_text, latest_checkpoint, read_checkpoint_meta
from vitas.il.policy import CAMERAS, POLICY_KIND, DiffusionPolicy, load_policy


def wilson_interval(successes: int, n: int) -> tuple[float, float]:
    """95% Wilson score interval (shared with the RL evaluator)."""
    from vitas.rl.train import wilson_interval as _w

    return _w(successes, n)


def rollout(
    env: Any, policy: DiffusionPolicy, seed: int, max_steps: int, rig: Any = None,
    generator: torch.Generator | None = None, **predict_kw: Any,
) -> dict[str, Any]:
    """One episode with action chunking; returns {"success", "steps", "inference_ms"}."""
    cfg = policy.config
    obs, info = env.reset(seed=seed)
    keys = policy.obs_keys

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
            obs, _, terminated, truncated, info = env.step(np.clip(a, -1.0, 1.0))
            steps += 1
            hist.append(frame(obs))
            success = success or bool(info["is_success"])
            done = terminated or truncated
            if done or success or steps >= max_steps:
                break
    return {"success": success, "steps": steps, "inference_ms": float(np.mean(times)) if times else 0.0}


def evaluate(
    checkpoint: Path, episodes: int, seed: int = 100000, use_ema: bool = True,
    max_steps: int | None = None, task: str | None = None, **predict_kw: Any,
) -> dict[str, Any]:
    """Success rate of the policy in ``checkpoint`` over ``episodes`` episodes."""
    from tqdm import tqdm

    from vitas import envs
    from vitas.il.collect import EXTRA_CAMERAS, CameraRig

    meta = read_checkpoint_meta(checkpoint, kind=POLICY_KIND)["meta"]
    policy = load_policy(str(checkpoint), use_ema=use_ema)
    task = task or meta.get("task")
    if not task:
        raise ValueError(f"{checkpoint} records no task; pass --task")
    env_options = dict(meta.get("env_options", {}))
    if max_steps:
        env_options["max_episode_steps"] = max_steps
    steps_cap = int(env_options.get("max_episode_steps", 300))
    env = envs.make(task, **env_options)
    extra = {k: EXTRA_CAMERAS[k] for k in policy.obs_keys if k in CAMERAS and k != "rgb"}
    rig = CameraRig(env, extra, policy.shapes.image_size) if extra else None
    gen = torch.Generator().manual_seed(seed)
    results = []
    try:
        for i in tqdm(range(episodes), desc=f"eval {task}", unit="ep", disable=not sys.stderr.isatty()):
            results.append(rollout(env, policy, seed + i, steps_cap, rig, gen, **predict_kw))
    finally:
        if rig is not None:
            rig.close()
        env.close()
    k = sum(r["success"] for r in results)
    lo, hi = wilson_interval(k, episodes)
    return {
        "task": task, "encoder": policy.config.encoder, "checkpoint": str(checkpoint),
        "update": meta.get("update"), "ema": use_ema, "episodes": episodes, "successes": k,
        "success_rate": k / episodes, "ci95": [lo, hi], "seed": seed,
        "mean_steps": float(np.mean([r["steps"] for r in results])),
        "inference_ms_per_chunk": float(np.mean([r["inference_ms"] for r in results])),
        "inference": predict_kw.get("inference", policy.config.inference),
        "num_inference_steps": predict_kw.get("num_inference_steps", policy.config.num_inference_steps),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="vitas eval-il", description=__doc__.split("\n")[0])
    p.add_argument("run", help="run folder (its newest checkpoint) or a checkpoint path")
    p.add_argument("--checkpoint", help="a specific checkpoint (step_<N>) instead of the newest")
    p.add_argument("--episodes", type=int, default=50, help="evaluation episodes")
    p.add_argument("--seed", type=int, default=100000, help="reset seed of the first episode")
    p.add_argument("--inference", choices=("ddim", "ddpm"), default=None, help="sampler (default: the policy's)")
    p.add_argument("--steps", type=int, default=None, help="DDIM denoising steps (default: the policy's)")
    p.add_argument("--max-steps", type=int, default=None, help="episode length (default: as collected)")
    p.add_argument("--task", default=None, help="task (default: the one trained on)")
    p.add_argument("--no-ema", action="store_true", help="evaluate the raw weights, not the EMA")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: batch-1 inference gains nothing from more, and "
                   "oversubscribed threads on a shared CPU are 10x slower; 0 = torch default)")
    a = p.parse_args(list(sys.argv[1:] if argv is None else argv))
    if a.episodes < 1:
        p.error(f"--episodes must be >= 1, got {a.episodes}")
    if a.threads:
        torch.set_num_threads(a.threads)
    run = Path(a.run)
    if a.checkpoint:
        ckpt = Path(a.checkpoint)
    elif (run / "checkpoints").is_dir():
        ckpt = latest_checkpoint(run / "checkpoints", kind=POLICY_KIND)
        if ckpt is None:
            print(f"vitas eval-il: no valid checkpoint in {run / 'checkpoints'}", file=sys.stderr)
            return 2
    else:
        ckpt = run
    kw = {}
    if a.inference:
        kw["inference"] = a.inference
    if a.steps:
        kw["num_inference_steps"] = a.steps
    try:
        report = evaluate(ckpt, a.episodes, a.seed, not a.no_ema, a.max_steps, a.task, **kw)
    except ValueError as e:
        print(f"vitas eval-il: error: {e}", file=sys.stderr)
        return 2
    out = (run if (run / "checkpoints").is_dir() else ckpt.parent) / "eval_il.json"
    atomic_write_text(out, json.dumps(report, indent=2))
    print(json.dumps(report))
    lo, hi = report["ci95"]
    print(f"vitas eval-il: {report['task']} dp-{report['encoder']}: success "
          f"{report['success_rate']:.0%} ({report['successes']}/{report['episodes']}), "
          f"95% CI [{lo:.2f}, {hi:.2f}]")
    return 0
