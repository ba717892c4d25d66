"""``vitas eval RUN_DIR_OR_CHECKPOINT --episodes N [--video FILE]``: evaluate a PPO policy.

Prints one JSON object: {"success_rate", "ci95": [lo, hi] (Wilson score interval),
"mean_return", "std_return", "mean_length", "episodes", "checkpoint", "step", "task"}.

The policy samples its Gaussian (``--stochastic``) or acts with its mean (``--deterministic``),
clipped to [-1, 1]; the default is the run's ``eval_deterministic`` setting.
Episodes are spread evenly over the evaluation environments and each
environment counts only its first episodes, so short (e.g. successful) episodes are not
over-represented. ``--video out.gif`` (or .mp4 when imageio-ffmpeg is installed) writes the
camera frames of environment 0.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import torch
import tyro

from vitas.checkpoint import (
    CheckpointError,
    latest_checkpoint,
    load_checkpoint,
    load_module_state,
    unprefixed,
)
from vitas.config import check_int, parse_cli, run_command
from vitas.device import pick_device
from vitas.envs.vector import make_vector_env, task_env_fns
from vitas.methods.base import Method
from vitas.methods.registry import method_config_pins
from vitas.rl.agent import build_agent, make_obs_normalizer, obs_to_torch
from vitas.rl.config import TrainConfig, pin_task_options
from vitas.rl.ppo import ActorCritic, ObsNormalizer, clip_action
from vitas.runs import write_video
from vitas.spec import ObsSpec
from vitas.stats import wilson_interval

CKPT_KIND = "ppo"


def resolve_checkpoint(path: str | Path) -> Path:
    """A run folder (-> its newest checkpoint) or a checkpoint path -> checkpoint base path."""
    p = Path(path)
    if p.is_dir():
        folder = p / "checkpoints" if (p / "checkpoints").is_dir() else p
        base = latest_checkpoint(folder, kind=CKPT_KIND)
        if base is None:
            raise CheckpointError(f"no valid PPO checkpoint found in {folder}")
        return base
    base = p.with_suffix("") if p.suffix in (".json", ".safetensors") else p
    if not base.with_suffix(".json").is_file():
        raise CheckpointError(f"{path} is neither a run folder nor a checkpoint (.json missing)")
    return base


def load_agent(base: Path, device: torch.device) -> tuple[Method, ActorCritic, TrainConfig, dict]:
    """Rebuild the method and actor-critic of a checkpoint and load their weights.

    ``meta["_obs_normalizer"]`` is the run's observation normaliser with its saved statistics.
    """
    tensors, meta = load_checkpoint(base, kind=CKPT_KIND)
    cfg = TrainConfig.from_dict(
        pin_task_options(meta["config"], meta.get("spec"), meta.get("task_options"))
    )
    spec = ObsSpec.from_json(meta["spec"])
    method, policy = build_agent(meta["method"], meta["method_kwargs"], spec, meta["action_dim"], cfg, device)
    pins = method_config_pins(method, meta.get("method_config"))  # a default changed since
    if pins:
        method, policy = build_agent(meta["method"], {**meta["method_kwargs"], **pins}, spec,
                                     meta["action_dim"], cfg, device)
    meta["_obs_normalizer"] = make_obs_normalizer(cfg, spec)
    if "obs_normalizer" in meta:
        meta["_obs_normalizer"].load_state_dict(meta["obs_normalizer"])
    load_module_state(method, unprefixed("method", tensors), f"method {meta['method']!r}")
    load_module_state(policy, unprefixed("policy", tensors), "actor-critic")
    return method, policy, cfg, meta


@torch.no_grad()
def evaluate_policy(
    method: Method,
    policy: ActorCritic,
    cfg: TrainConfig,
    episodes: int,
    seed: int,
    device: torch.device,
    num_envs: int | None = None,
    deterministic: bool = True,
    video: str | Path | None = None,
    vector: str = "sync",
    obs_norm: ObsNormalizer | None = None,
) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``cfg.task``; returns the statistics (see module doc)."""
    if episodes < 1:
        raise ValueError(f"episodes={episodes} is invalid; allowed: >= 1")
    torch.manual_seed(seed)  # the sampled actions too: the same seed gives the same episodes
    n = min(episodes, num_envs or min(cfg.num_envs, 8))
    quota = np.full(n, episodes // n)
    quota[: episodes % n] += 1
    fns = task_env_fns(cfg.task, n, seed, cfg.frame_stack, cfg.env_kwargs)
    envs = make_vector_env(fns, vector)
    method.eval()
    policy.eval()
    returns: list[float] = []
    successes: list[bool] = []
    lengths: list[int] = []
    frames: list[np.ndarray] = []
    done_count = np.zeros(n, np.int64)
    ep_ret = np.zeros(n)
    ep_len = np.zeros(n, np.int64)
    env_errors = 0
    try:
        obs, _ = envs.reset(seed=[seed + i for i in range(n)])
        while (done_count < quota).any():
            if video is not None and done_count[0] < quota[0] and "rgb" in obs:
                frames.append(obs["rgb"][0, -1])
            feats = method.encode(obs_to_torch(obs if obs_norm is None else obs_norm(obs), device))
            action = policy.dist(feats).mean if deterministic else policy.dist(feats).sample()
            obs, reward, term, trunc, infos = envs.step(clip_action(action.cpu().numpy()))
            ep_ret += reward
            ep_len += 1
            done = np.logical_or(term, trunc)
            fi = infos.get("final_info", {})
            for i in np.flatnonzero(done):
                err = bool(fi.get("env_error", np.zeros(n))[i]) if "env_error" in fi else False
                env_errors += int(err)
                if done_count[i] < quota[i] and not err:
                    succ = bool(fi["is_success"][i]) if "is_success" in fi else False
                    returns.append(float(ep_ret[i]))
                    successes.append(succ)
                    lengths.append(int(ep_len[i]))
                    done_count[i] += 1
                ep_ret[i], ep_len[i] = 0.0, 0
    finally:
        envs.close()
    k = int(np.sum(successes))
    lo, hi = wilson_interval(k, len(successes))
    result = {
        "success_rate": k / len(successes),
        "ci95": [round(lo, 4), round(hi, 4)],
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_length": float(np.mean(lengths)),
        "episodes": len(successes),
        "successes": k,
        "task": cfg.task,
        "deterministic": deterministic,
        "env_errors": env_errors,
    }
    if video is not None and frames:
        result["video"] = str(write_video(video, frames))
    return result


def evaluate_checkpoint(
    path: str | Path,
    episodes: int = 20,
    seed: int = 10_000,
    device: str = "auto",
    video: str | Path | None = None,
    deterministic: bool | None = None,
    num_envs: int | None = None,
) -> dict[str, Any]:
    """Evaluate a run folder or checkpoint; returns the statistics plus checkpoint and step.

    ``deterministic=None`` uses the run's ``eval_deterministic`` setting.
    """
    base = resolve_checkpoint(path)
    dev = pick_device(device)
    method, policy, cfg, meta = load_agent(base, dev)
    if deterministic is None:
        deterministic = cfg.eval_deterministic
    res = evaluate_policy(
        method,
        policy,
        cfg,
        episodes,
        seed,
        dev,
        num_envs,
        deterministic,
        video,
        obs_norm=meta.pop("_obs_normalizer"),
    )
    res["checkpoint"] = str(base) + ".json"
    res["step"] = int(meta["counters"]["global_step"])
    return res


@dataclass
class EvalArgs:
    """Evaluate a PPO policy; prints one JSON object (see ``vitas.rl.evaluate``)."""

    path: tyro.conf.Positional[Annotated[str, tyro.conf.arg(metavar="RUN_OR_CHECKPOINT")]]
    """run folder (its newest checkpoint) or checkpoint file"""
    episodes: int = 20
    """number of episodes"""
    seed: int = 10_000
    """environment (and action sampling) seed"""
    device: str = "auto"
    """torch device: auto (CUDA, else MPS, else CPU), cpu, cuda, cuda:N, mps"""
    num_envs: int | None = None
    """parallel evaluation environments (default: min(the run's num_envs, 8, episodes))"""
    video: str | None = None
    """write environment 0's episodes to this .gif (or .mp4 with imageio-ffmpeg)"""
    deterministic: tyro.conf.FlagCreatePairsOff[bool] = False
    """act with the Gaussian's mean (default: the run's eval_deterministic)"""
    stochastic: tyro.conf.FlagCreatePairsOff[bool] = False
    """sample actions from the Gaussian policy (default: the run's eval_deterministic)"""

    def __post_init__(self) -> None:
        check_int("episodes", self.episodes, lo=1)
        if self.num_envs is not None:
            check_int("num_envs", self.num_envs, lo=1)
        if self.deterministic and self.stochastic:
            raise ValueError("--deterministic and --stochastic exclude each other; pass one")

    @property
    def mode(self) -> bool | None:
        """True: the mean action; False: sampled; None: the run's ``eval_deterministic``."""
        return True if self.deterministic else False if self.stochastic else None


def main(argv: list[str] | None = None) -> int:
    """``vitas eval PATH [FLAGS]``; the exit code (``vitas.config.run_command``)."""
    argv = list(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        args = parse_cli(EvalArgs, argv, prog="vitas eval", description=__doc__.split("\n\n")[0])
        res = evaluate_checkpoint(
            args.path,
            args.episodes,
            args.seed,
            args.device,
            args.video,
            args.mode,
            args.num_envs,
        )
        print(json.dumps(res))
        return 0

    return run_command("vitas eval", body)


if __name__ == "__main__":
    raise SystemExit(main())
