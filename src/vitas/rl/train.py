"""``vitas train``: PPO on a tactile task with a representation method (ViTaS by default).

  vitas train                                   # ViTaS on insertion-easy, cpu preset
  vitas train --task insertion --preset paper --seed 2
  vitas train --resume runs/insertion-easy__vitas__s1__20261213-012345
  vitas train --help                            # every field of TrainConfig

One iteration = a rollout of num_envs x num_steps steps (no gradients; ``method.encode``) and
``update_epochs`` epochs of minibatch updates (``vitas.rl.ppo.ppo_update``). Observations stay in
their environment dtype (uint8 images) in the rollout buffer and go to the device per minibatch.

Run folder (its lifecycle is ``vitas.runs.TrainingRun``): config.json, metrics.jsonl (one record
per iteration), tb/ (TensorBoard), checkpoints/step_<N>.{safetensors,json} (step 0, every
checkpoint_every steps, final), curve.png, eval.json (final evaluation).

Resume: the newest intact checkpoint restores weights, optimizer, reward normaliser, step /
iteration / minibatch-update counters (the T_switch phase), episode counters and every RNG;
metrics after the checkpoint are dropped before training goes on, so nothing is duplicated.
Environments restart their episodes at resume (simulator state is not checkpointed).

Exit codes (``vitas.config.run_command``): 0 done, 2 bad input, 3 stopped on a non-finite loss
(the last good checkpoint is intact), 130 interrupted.
"""

from __future__ import annotations

import json
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from vitas.checkpoint import (
    CheckpointError,
    list_checkpoints,
    load_module_state,
    load_optimizer_state,
    optimizer_state,
    prefixed,
    read_checkpoint_meta,
    restore_rng_state,
    rng_state,
    unprefixed,
)
from vitas.config import run_command
from vitas.device import fused_optimizer, pick_device
from vitas.envs.registry import recorded_options, resolve_options
from vitas.envs.vector import count_env_errors, make_vector_env, task_env_fns
from vitas.rl.agent import build_agent, env_spec, make_obs_normalizer, obs_to_torch, seed_everything
from vitas.rl.config import (
    TrainConfig,
    parse_config,
    parse_resume,
    pin_method_options,
    pin_task_options,
)
from vitas.rl.evaluate import evaluate_checkpoint
from vitas.rl.ppo import (
    PPOHyper,
    RewardNormalizer,
    Rollout,
    clip_action,
    compute_gae,
    ppo_update,
)
from vitas.runs import RunFolder, TrainingRun, default_run_dir, plot_curve

CKPT_KIND = "ppo"
SUCCESS_WINDOW = 32  # episodes averaged into charts/success_rate and charts/episodic_return
RESUME = "vitas train --resume"


# ---------------------------------------------------------------------------------------------
# the trainer
# ---------------------------------------------------------------------------------------------
class Trainer:
    """Owns the envs, the agent, the optimizer and the counters of one run.

    ``train(run)`` repeats rollout -> update -> log -> checkpoint (``_rollout``, ``_update``,
    ``_log``, ``_maybe_checkpoint``) until ``total_steps`` or the ``max_train_minutes`` cap.
    ``clock`` (seconds, monotonic) times iterations and the cap; tests may replace it.
    """

    def __init__(self, cfg: TrainConfig, device: torch.device) -> None:
        self.cfg = cfg
        self.device = device
        if cfg.torch_threads:
            torch.set_num_threads(cfg.torch_threads)
        seed_everything(cfg.seed)
        # every task option as trained, defaults included (config.json and each checkpoint)
        self.task_options = recorded_options(cfg.task, **cfg.env_kwargs)
        fns = task_env_fns(cfg.task, cfg.num_envs, cfg.seed, cfg.frame_stack, cfg.env_kwargs)
        self.envs = make_vector_env(fns, cfg.vector)
        try:
            self.spec, self.action_dim = env_spec(self.envs)
            self.method_kwargs = cfg.method_kwargs
            self.method, self.policy = build_agent(
                cfg.method, self.method_kwargs, self.spec, self.action_dim, cfg, device
            )
        except BaseException:
            self.envs.close()
            raise
        params = list(self.method.parameters()) + list(self.policy.parameters())
        self.optimizer = torch.optim.Adam(
            params, lr=cfg.learning_rate, eps=cfg.adam_eps, fused=fused_optimizer(device)
        )
        self.perm_gen = torch.Generator().manual_seed(cfg.seed)
        self.reward_norm = RewardNormalizer(cfg.num_envs, cfg.gamma, clip=cfg.reward_clip)
        self.obs_norm = make_obs_normalizer(cfg, self.spec)
        self.hp = PPOHyper(
            update_epochs=cfg.update_epochs,
            minibatch_size=cfg.minibatch_size,
            clip_coef=cfg.clip_coef,
            vf_coef=cfg.vf_coef,
            ent_coef=cfg.ent_coef,
            clip_vloss=cfg.clip_vloss,
            norm_adv=cfg.norm_adv,
            max_grad_norm=cfg.max_grad_norm,
            target_kl=cfg.target_kl,
            grad_clip=cfg.grad_clip,
            segment_length=self.method.minibatch_segment(),
        )
        n = cfg.num_envs
        self.global_step = 0
        self.iteration = 0
        self.update_index = 0  # minibatch updates so far (BatchInfo.update_index - 1)
        self.env_errors = 0
        self.episodes = 0
        self.episode_id = np.zeros(n, np.int64)
        self.recent: deque[tuple[float, float, int]] = deque(maxlen=SUCCESS_WINDOW)
        self._alloc_buffers()
        self._env_seed_base = cfg.seed
        self.clock: Callable[[], float] = time.monotonic
        self._bar: Any = tqdm(disable=True)  # train() opens the real progress bar
        self._steps_session = 0

    # --- buffers ---------------------------------------------------------------------------
    def _alloc_buffers(self) -> None:
        """Rollout buffers [T, N, ...] (T = num_steps, N = num_envs); observations keep their
        environment dtype (rgb uint8)."""
        T, N = self.cfg.num_steps, self.cfg.num_envs
        self.buf_obs = {
            k: _obs_buffer(T, N, k, sp.shape, _torch_dtype(sp.dtype))
            for k, sp in self.envs.single_observation_space.spaces.items()
        }
        self.buf_act = torch.zeros((T, N, self.action_dim))
        self.buf_logp = torch.zeros((T, N))
        self.buf_val = torch.zeros((T, N))
        self.buf_rew = torch.zeros((T, N))
        self.buf_start = torch.zeros((T, N))
        self.buf_env = torch.arange(N).repeat(T, 1)
        self.buf_tstep = torch.zeros((T, N), dtype=torch.long)
        self.buf_epid = torch.zeros((T, N), dtype=torch.long)

    # --- checkpoints -----------------------------------------------------------------------
    def state(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """Everything a resume needs: (tensors, JSON meta) for ``TrainingRun.save``."""
        tensors = {
            **prefixed("method", self.method.state_dict()),
            **prefixed("policy", self.policy.state_dict()),
        }
        opt_t, opt_js = optimizer_state(self.optimizer)
        rng_t, rng_js = rng_state()
        tensors.update(opt_t)
        tensors.update(rng_t)
        tensors["rng/perm_generator"] = self.perm_gen.get_state()
        meta = {
            "config": self.cfg.to_dict(),
            "method": self.cfg.method,
            "method_kwargs": self.method_kwargs,
            "method_config": self.method.config_dict(),
            "spec": asdict(self.spec),
            "task_options": self.task_options,
            "action_dim": self.action_dim,
            "counters": {
                "global_step": self.global_step,
                "iteration": self.iteration,
                "update_index": self.update_index,
                "env_errors": self.env_errors,
                "episodes": self.episodes,
                "episode_id": self.episode_id.tolist(),
            },
            "recent_episodes": list(self.recent),
            "reward_normalizer": self.reward_norm.state_dict(),
            "obs_normalizer": self.obs_norm.state_dict(),
            "optimizer": opt_js,
            "rng": rng_js,
        }
        return tensors, meta

    def save(self, run: TrainingRun, final: bool = False) -> Path:
        """Checkpoint the current step into ``run``; returns its base path."""
        tensors, meta = self.state()
        meta["final"] = final
        return run.save(self.global_step, tensors, meta)

    def load_state(self, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> int:
        """Restore from a checkpoint's (tensors, meta); returns its step (``TrainingRun.resume``)."""
        if meta.get("method") != self.cfg.method or meta.get("action_dim") != self.action_dim:
            raise CheckpointError(
                f"checkpoint is for method {meta.get('method')!r} with "
                f"{meta.get('action_dim')} actions; this run has {self.cfg.method!r} with "
                f"{self.action_dim}"
            )
        load_module_state(self.method, unprefixed("method", tensors), f"method {self.cfg.method!r}")
        load_module_state(self.policy, unprefixed("policy", tensors), "actor-critic")
        load_optimizer_state(self.optimizer, tensors, meta["optimizer"])
        restore_rng_state(tensors, meta["rng"])
        self.perm_gen.set_state(tensors["rng/perm_generator"])
        self.reward_norm.load_state_dict(meta["reward_normalizer"])
        self.obs_norm.load_state_dict(meta["obs_normalizer"])
        c = meta["counters"]
        self.global_step, self.iteration = int(c["global_step"]), int(c["iteration"])
        self.update_index, self.env_errors = int(c["update_index"]), int(c["env_errors"])
        self.episodes = int(c["episodes"])
        self.episode_id = np.asarray(c["episode_id"], np.int64) + 1  # episodes restart at resume
        self.recent = deque((tuple(r) for r in meta["recent_episodes"]), maxlen=SUCCESS_WINDOW)
        self._env_seed_base = self.cfg.seed + 100_003 * self.iteration
        return self.global_step

    # --- the loop: rollout -> update -> log -> checkpoint ----------------------------------
    def train(self, run: TrainingRun) -> Path:
        """Train to ``total_steps`` (or the time cap); returns the final checkpoint's base path.

        A non-finite loss stops before its minibatch is applied (``vitas.config.NonFiniteLoss``,
        naming the last good checkpoint); the final checkpoint is saved on every other exit.
        """
        cfg = self.cfg
        self._bar = tqdm(
            total=cfg.total_steps,
            initial=self.global_step,
            unit="step",
            disable=not cfg.progress,
            dynamic_ncols=True,
            smoothing=0.1,
        )
        try:
            with run.session():
                if self.global_step == 0:
                    self.save(run)
                self._next_ckpt = self._next_checkpoint_step()
                self._start_episodes()
                self._t_session, self._steps_session = self.clock(), 0
                self._deadline = (
                    self._t_session + 60 * cfg.max_train_minutes if cfg.max_train_minutes else None
                )
                self._last_iter_s = 0.0  # stop when the next iteration would end past the deadline
                while self.global_step < cfg.total_steps and not self._out_of_time():
                    self._set_learning_rate()
                    t0 = self.clock()
                    rollout = self._rollout()
                    t1 = self.clock()
                    stats = self._update(rollout)
                    t2 = self.clock()
                    self._last_iter_s = t2 - t0
                    self._log(run, stats, t1 - t0, t2 - t1)
                    if self._steps_session == cfg.num_envs * cfg.num_steps:
                        self._forecast()
                    self._maybe_checkpoint(run)
                return self.save(run, final=True)
        finally:
            self._bar.close()

    def _forecast(self) -> None:
        """After the session's first iteration: say when the time cap will stop training short
        of ``total_steps`` (the rate of that iteration, so a rough figure), once, on stderr."""
        if self._deadline is None or self._last_iter_s <= 0:
            return
        per_iter = self.cfg.num_envs * self.cfg.num_steps
        left_iters = max(0.0, self._deadline - self.clock()) // self._last_iter_s
        reach = self.global_step + int(left_iters) * per_iter
        if reach >= self.cfg.total_steps:
            return
        print(
            f"\nnote: at {per_iter / self._last_iter_s:.0f} steps/s this session reaches ~{reach:,} "
            f"of {self.cfg.total_steps:,} steps before max_train_minutes={self.cfg.max_train_minutes} "
            f"(encoders in {'bfloat16' if self.method.compute_dtype == torch.bfloat16 else 'float32'}); "
            f"give it more time with --max-train-minutes M "
            f"or train to total_steps with --max-train-minutes None",
            file=sys.stderr,
        )

    def _out_of_time(self) -> bool:
        """Whether the next iteration would end past the ``max_train_minutes`` deadline."""
        if self._deadline is None or self.clock() + self._last_iter_s < self._deadline:
            return False
        print(
            f"\nmax_train_minutes={self.cfg.max_train_minutes} reached at step "
            f"{self.global_step} of {self.cfg.total_steps}",
            file=sys.stderr,
        )
        return True

    def _set_learning_rate(self) -> None:
        """``anneal_lr``: lr of iteration i (0-based) = (1 - i / num_updates) * learning_rate."""
        if self.cfg.anneal_lr:
            frac = 1.0 - self.iteration / self.cfg.num_updates
            for g in self.optimizer.param_groups:
                g["lr"] = frac * self.cfg.learning_rate

    def _start_episodes(self) -> None:
        """Reset every environment (seeded; a resumed run uses new seeds) and the per-env
        episode bookkeeping [N]."""
        N = self.cfg.num_envs
        obs, _ = self.envs.reset(seed=[self._env_seed_base + i for i in range(N)])
        self.obs_norm.update(obs)
        self._obs = self.obs_norm(obs)
        self._next_start = np.ones(N, bool)  # the next observation starts an episode
        self._tstep = np.zeros(N, np.int64)
        self._ep_ret = np.zeros(N, np.float64)
        self._ep_len = np.zeros(N, np.int64)

    def _rollout(self) -> Rollout:
        """num_steps steps of every env (no gradients; ``method.encode``), then GAE."""
        cfg = self.cfg
        self.method.eval()
        self.policy.eval()
        for t in range(cfg.num_steps):
            self._step(t)
            self._bar.update(cfg.num_envs)
        with torch.inference_mode():
            next_value = self.policy.value(
                self.method.encode(obs_to_torch(self._obs, self.device))
            ).cpu()
        adv, ret = compute_gae(
            self.buf_rew,
            self.buf_val,
            self.buf_start,
            next_value,
            torch.from_numpy(self._next_start.astype(np.float32)),
            cfg.gamma,
            cfg.gae_lambda,
        )
        return Rollout(
            obs={k: _flat(v) for k, v in self.buf_obs.items()},
            actions=_flat(self.buf_act),
            logprobs=_flat(self.buf_logp),
            values=_flat(self.buf_val),
            advantages=_flat(adv),
            returns=_flat(ret),
            env_index=_flat(self.buf_env),
            time_step=_flat(self.buf_tstep),
            episode_id=_flat(self.buf_epid),
            num_envs=cfg.num_envs,
        )

    def _step(self, t: int) -> None:
        """Rollout step ``t``: act on the current observations, step the envs, fill row t."""
        N = self.cfg.num_envs
        for k, v in self._obs.items():
            self.buf_obs[k][t] = torch.from_numpy(v)
        self.buf_start[t] = torch.from_numpy(self._next_start.astype(np.float32))
        self.buf_tstep[t] = torch.from_numpy(self._tstep)
        self.buf_epid[t] = torch.from_numpy(self.episode_id)
        with torch.inference_mode():
            feats = self.method.encode(obs_to_torch(self._obs, self.device))
            action, logp, value = self.policy.act(feats)
        self.buf_act[t], self.buf_logp[t], self.buf_val[t] = action.cpu(), logp.cpu(), value.cpu()
        obs, reward, term, trunc, infos = self.envs.step(clip_action(action.cpu().numpy()))
        self.obs_norm.update(obs)
        self._obs = self.obs_norm(obs)
        self.global_step += N
        self._steps_session += N
        reward = np.asarray(reward, np.float64)
        done = np.logical_or(term, trunc)
        self.env_errors += count_env_errors(infos)
        err_env = _final_flag(infos, "env_error", N)
        self._ep_ret += reward
        self._ep_len += 1
        success = _final_flag(infos, "is_success", N)
        for i in np.flatnonzero(done):
            if not err_env[i]:
                self.recent.append((float(self._ep_ret[i]), float(success[i]), int(self._ep_len[i])))
                self.episodes += 1
        self.buf_rew[t] = torch.from_numpy(self._train_rewards(reward, term, trunc, err_env, infos))
        self._next_start = done
        self._ep_ret[done], self._ep_len[done], self._tstep[done] = 0.0, 0, 0
        self._tstep[~done] += 1
        self.episode_id[done] += 1

    def _train_rewards(
        self,
        reward: np.ndarray,
        term: np.ndarray,
        trunc: np.ndarray,
        err_env: np.ndarray,
        infos: dict[str, Any],
    ) -> np.ndarray:
        """The rewards PPO learns from, float32 [N]: scaled by the running std of the discounted
        return (``norm_reward``), plus ``gamma * V(final obs)`` where a time limit truncated the
        episode (not where it terminated, nor where the environment failed)."""
        done = np.logical_or(term, trunc)
        r = self.reward_norm(reward, done) if self.cfg.norm_reward else reward.astype(np.float32)
        boot = np.flatnonzero(trunc & ~term & ~err_env)
        if len(boot):
            fin = self.obs_norm(_stack_final_obs(infos, boot))
            with torch.inference_mode():
                fv = self.policy.value(self.method.encode(obs_to_torch(fin, self.device)))
            r = r.copy()
            r[boot] += self.cfg.gamma * fv.cpu().numpy()
        return np.asarray(r, np.float32)

    def _update(self, rollout: Rollout) -> dict[str, float]:
        """``update_epochs`` epochs of minibatch PPO updates (Eq. 8); returns their statistics."""
        stats, self.update_index = ppo_update(
            self.method,
            self.policy,
            self.optimizer,
            rollout,
            self.hp,
            self.update_index,
            self.device,
            self.perm_gen,
        )
        self.iteration += 1
        return stats

    def _log(self, run: TrainingRun, stats: dict[str, float], t_roll: float, t_upd: float) -> None:
        """One metrics record for the iteration (metrics.jsonl, TensorBoard, progress bar)."""
        sps = self._steps_session / max(self.clock() - self._t_session, 1e-9)
        record = self._record(stats, sps, t_roll, t_upd)
        run.log(record)
        post = {
            "sps": f"{record['sps']:.0f}",
            "success": _fmt(record["charts/success_rate"]),
            "ret": _fmt(record["charts/episodic_return"], 1),
        }
        if self._deadline is not None:  # the bar's ETA is for total_steps; this is the time cap
            left = max(0.0, self._deadline - self.clock())
            post["stop_in"] = f"{int(left // 60)}:{int(left % 60):02d}"
        self._bar.set_postfix(post)

    def _next_checkpoint_step(self) -> int:
        every = self.cfg.checkpoint_every
        return (self.global_step // every + 1) * every

    def _maybe_checkpoint(self, run: TrainingRun) -> None:
        """A periodic checkpoint every ``checkpoint_every`` steps (the final one is separate)."""
        if self._next_ckpt <= self.global_step < self.cfg.total_steps:
            self.save(run)
            self._next_ckpt = self._next_checkpoint_step()

    def _record(self, stats: dict[str, float], sps: float, t_roll: float, t_upd: float) -> dict:
        rec: dict[str, Any] = {
            "step": self.global_step,
            "iteration": self.iteration,
            "update_index": self.update_index,
            "sps": sps,
        }
        rec.update({f"losses/{k}": v for k, v in stats.items()})
        if self.recent:
            arr = np.asarray(self.recent, np.float64)
            rec["charts/episodic_return"] = float(arr[:, 0].mean())
            rec["charts/success_rate"] = float(arr[:, 1].mean())
            rec["charts/episodic_length"] = float(arr[:, 2].mean())
        else:
            rec["charts/episodic_return"] = rec["charts/success_rate"] = None
            rec["charts/episodic_length"] = None
        rec["charts/episodes"] = self.episodes
        rec["charts/env_errors"] = self.env_errors
        rec["charts/learning_rate"] = self.optimizer.param_groups[0]["lr"]
        rec["perf/rollout_s"], rec["perf/update_s"] = t_roll, t_upd
        return rec

    def close(self) -> None:
        self.envs.close()


def _obs_buffer(
    T: int, N: int, key: str, shape: tuple[int, ...], dtype: torch.dtype
) -> torch.Tensor:
    """A zero rollout buffer [T, N, *shape] for observation ``key``.

    A frame stack ``rgb`` [F, H, W, 3] is stored as [T, N, H, W, F, 3] and returned as a permuted
    view with the logical shape [T, N, F, H, W, 3]: the values and the shape the method sees are
    the same, but a minibatch gathered from it (``rollout.obs["rgb"][idx]``) keeps that layout, so
    ``vitas.nets.encoders.rgb_to_float`` gets its channels-last input without a transposing copy
    (~2x cheaper gather + conversion per minibatch; docs/benchmarks.md).
    """
    if key == "rgb" and len(shape) == 4 and shape[-1] == 3:
        f, h, w, c = shape
        return torch.zeros((T, N, h, w, f, c), dtype=dtype).permute(0, 1, 4, 2, 3, 5)
    return torch.zeros((T, N, *shape), dtype=dtype)


def _flat(x: torch.Tensor) -> torch.Tensor:
    """[T, N, ...] -> [T * N, ...] (sample index = t * N + n)."""
    return x.reshape(-1, *x.shape[2:])


def _fmt(x: float | None, nd: int = 2) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def _torch_dtype(dtype: np.dtype) -> torch.dtype:
    return torch.from_numpy(np.zeros(1, dtype=dtype)).dtype


def _final_flag(infos: dict, key: str, n: int) -> np.ndarray:
    """Per-env bool of ``final_info[key]`` (False where the env did not finish)."""
    out = np.zeros(n, bool)
    fi = infos.get("final_info")
    if isinstance(fi, dict) and key in fi:
        mask = np.asarray(fi.get(f"_{key}", np.ones(n, bool)), bool)
        out[mask] = np.asarray(fi[key])[mask].astype(bool)
    return out


def _stack_final_obs(infos: dict, idx: np.ndarray) -> dict[str, np.ndarray]:
    finals = [infos["final_obs"][i] for i in idx]
    return {k: np.stack([f[k] for f in finals]) for k in finals[0]}


# ---------------------------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------------------------
def _open_run(cfg: TrainConfig, trainer: Trainer, resume_dir: Path | None) -> TrainingRun:
    """A new run folder, or ``resume_dir`` restored into ``trainer`` from its newest checkpoint."""
    kw: dict[str, Any] = {
        "kind": CKPT_KIND,
        "keep": cfg.keep_checkpoints + 1,  # the periodic ones + the final one
        "keep_first": True,  # step 0: the untrained baseline
        "resume_command": RESUME,
    }
    if resume_dir is None:
        run_dir = (
            Path(cfg.run_dir)
            if cfg.run_dir
            else default_run_dir(cfg.runs_root, cfg.task, cfg.method, cfg.seed)
        )
        return TrainingRun.create(
            run_dir,
            {**cfg.to_dict(), "method_kwargs": trainer.method_kwargs,
             "task_options": trainer.task_options},
            **kw,
        )
    run = TrainingRun.open(resume_dir, **kw)
    run.resume(trainer.load_state)
    run.update_config(total_steps=cfg.total_steps)  # --total-steps may change the target
    print(
        f"resuming {run.path} from {run.last_checkpoint.name} (step {trainer.global_step}, "
        f"minibatch update {trainer.update_index}; dropped {run.dropped} metric records "
        "written after it)",
        file=sys.stderr,
    )
    if trainer.global_step >= cfg.total_steps:
        print(
            f"run already complete ({trainer.global_step} >= total_steps "
            f"{cfg.total_steps}); pass --total-steps to extend it",
            file=sys.stderr,
        )
    return run


def resolved_config(cfg: TrainConfig) -> dict[str, Any]:
    """What a run of ``cfg`` would train, fully resolved (``vitas train --print-config``): the
    TrainConfig fields after the preset and the flags, the method's options (preset + flags)
    and its whole config as built for this task's observations, and the task's options after
    its defaults. Builds one environment and the method (validating both); trains nothing."""
    envs = make_vector_env(
        task_env_fns(cfg.task, 1, cfg.seed, cfg.frame_stack, cfg.env_kwargs), "sync"
    )
    try:
        spec, action_dim = env_spec(envs)
    finally:
        envs.close()
    method, _ = build_agent(  # as the trainer builds it (option and minibatch checks included)
        cfg.method, cfg.method_kwargs, spec, action_dim, cfg, torch.device("cpu")
    )
    train = {k: v for k, v in cfg.to_dict().items() if k != "print_config"}
    return {
        "train": train,
        "method": {
            "name": cfg.method,
            "options": cfg.method_kwargs,
            "config": method.config_dict(),
            "parameters": sum(p.numel() for p in method.parameters()),
        },
        "env": {
            "task": cfg.task,
            "options": resolve_options(cfg.task, **cfg.env_kwargs),
            "observation_spec": asdict(spec),
            "action_dim": action_dim,
        },
    }


def run_training(cfg: TrainConfig, resume_dir: Path | None = None) -> int:
    """Train (a new run, or continue ``resume_dir``), plot, evaluate; prints the summary."""
    device = pick_device(cfg.device)
    trainer = Trainer(cfg, device)  # validates task / method / options before touching disk
    try:
        run = _open_run(cfg, trainer, resume_dir)
        n_params = sum(p.numel() for p in trainer.method.parameters())
        print(
            f"training {cfg.method} ({n_params / 1e6:.2f}M params) on {cfg.task} with PPO "
            f"[{cfg.preset} preset: {cfg.num_envs} envs x {cfg.num_steps} steps, minibatch "
            f"{cfg.minibatch_size}, {cfg.update_epochs} epochs] on {device}, encoders in "
            f"{str(trainer.method.compute_dtype or torch.float32).replace('torch.', '')} "
            f"-> {run.path}",
            file=sys.stderr,
        )
        t0 = time.time()
        final = trainer.train(run)
        wall = time.time() - t0
        plot_curve(run.metrics.path, run.folder.curve_path, title=f"{cfg.method} on {cfg.task}")
    finally:
        trainer.close()

    summary: dict[str, Any] = {
        "run_dir": str(run.path),
        "curve": str(run.folder.curve_path),
        "checkpoint": str(final) + ".json",
        "steps": trainer.global_step,
        "train_wall_s": round(wall, 1),
    }
    if cfg.eval_episodes > 0:
        ev = evaluate_checkpoint(
            final,
            episodes=cfg.eval_episodes,
            seed=cfg.seed + 1_000_000,
            device=cfg.device,
            deterministic=cfg.eval_deterministic,
        )
        (run.path / "eval.json").write_text(json.dumps(ev, indent=2))
        summary["eval"] = ev
    print(json.dumps(summary, indent=2))
    print(
        f"\nrun folder: {run.path}\ncurve:      {run.folder.curve_path}\ncheckpoint: "
        f"{final}.json (+ .safetensors)",
        file=sys.stderr,
    )
    return 0


def _newest_meta(checkpoints: Path) -> dict[str, Any]:
    """The meta of the newest readable checkpoint ({} without one; the resume itself then
    reports which checkpoints it skipped and why)."""
    for base in reversed(list_checkpoints(checkpoints)):
        try:
            return read_checkpoint_meta(base, kind=CKPT_KIND)["meta"]
        except CheckpointError:
            continue
    return {}


def main(argv: list[str] | None = None) -> int:
    """``vitas train [FLAGS]`` or ``vitas train --resume RUN_DIR [FLAGS]``; the exit code
    (``vitas.config.run_command``: 2 bad input, 3 non-finite loss, 130 interrupted)."""
    argv = list(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        if any(a == "--resume" or a.startswith("--resume=") for a in argv):
            args = parse_resume(argv)
            folder = RunFolder.open(args.resume)
            saved = folder.read_config()
            newest = _newest_meta(folder.checkpoints_dir)
            saved = pin_task_options(saved, None if "task_options" in saved else newest.get("spec"))
            saved = pin_method_options(saved, newest.get("spec"), newest.get("method_config"))
            cfg = args.apply(saved)
            return run_training(cfg, resume_dir=Path(args.resume))
        cfg = parse_config(argv)
        if cfg.print_config:
            print(json.dumps(resolved_config(cfg), indent=2))
            return 0
        return run_training(cfg)

    return run_command(
        "vitas train", body, resume_hint=f"`{RESUME} RUN_DIR` continues from the last checkpoint"
    )


if __name__ == "__main__":
    raise SystemExit(main())
