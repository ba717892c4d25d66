"""``vitas train-il``: train a Diffusion Policy on demonstrations, with any registered method.

  vitas train-il --demos demos/stack.zarr                        # ViTaS (cpu preset)
  vitas train-il --demos demos/stack.zarr --method dp-cnn --epochs 200 --seed 2
  vitas train-il --demos demos/stack.zarr --method m3l --method-options mask_ratio=0.9
  vitas train-il --demos demos/stack.zarr --policy-options down_dims=[256,512,1024]
  vitas train-il --resume runs/stack__dp-vitas__s1__20261213-012345
  vitas train-il --help

One update = one minibatch: ``policy.compute_loss`` (the diffusion loss plus the method's named
losses, Eq. 8: ViTaS adds lambda * L_CON + mu * L_VAE), AdamW (lr 1e-4, betas (0.95, 0.999), wd
1e-6), diffusers' ``get_cosine_schedule_with_warmup`` (DP's schedule), gradient clipping, then an
EMA update (power 0.75). The normaliser is fitted on the demonstrations before the first update
and saved inside the policy.

Run folder (shared with the RL trainer: ``vitas.runs`` / ``vitas.checkpoint``): config.json,
metrics.jsonl, tb/, checkpoints/step_<update>.{safetensors,json} (weights, EMA weights,
optimizer, LR schedule position, RNG states, counters, the method's name and options),
curve.png. ``--resume RUN`` continues from the newest valid checkpoint, at the same batch of the
same epoch (epoch orders are a pure function of the seed and the epoch), with metrics after the
checkpoint dropped.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from diffusers.optimization import get_cosine_schedule_with_warmup
from tqdm import tqdm

from vitas.checkpoint import (
    load_module_state,
    load_optimizer_state,
    optimizer_state,
    prefixed,
    restore_rng_state,
    rng_state,
    unprefixed,
)
from vitas.config import (
    check,
    check_float,
    check_int,
    config_from_dict,
    config_to_dict,
    parse_cli,
    parse_kv,
    run_command,
)
from vitas.device import pick_device
from vitas.envs.registry import list_tasks, recorded_options
from vitas.il.actions import check_abs_pos_task
from vitas.il.data import IMAGE_KEYS, DemoSequenceDataset, epoch_order, open_demos
from vitas.il.policy import (
    POLICY_KIND,
    DiffusionPolicy,
    DiffusionPolicyConfig,
    PolicyShapes,
    ema_tensors,
    load_ema_tensors,
    make_ema,
    make_optimizer,
    update_step,
)
from vitas.methods.registry import method_info, preset_options
from vitas.runs import RunFolder, TrainingRun, default_run_dir, plot_curve

PROG = "vitas train-il"
RESUME_HINT = "`vitas train-il --resume RUN_DIR` continues from the last checkpoint"
VAL_WINDOWS = 256  # held-out windows scored per record (evenly spaced over the held-out demos)
VAL_SEED = 12345  # noise and diffusion steps of the held-out score
_POLICY_FIELDS = tuple(f.name for f in fields(DiffusionPolicyConfig) if f.name not in ("method", "method_options"))


@dataclass
class TrainILConfig:
    """Train a Diffusion Policy on demonstrations (DP's defaults unless noted).

    ``vitas train-il --resume RUN_DIR [--device D]`` continues a run.
    """

    demos: str
    """demos.zarr folder written by `vitas collect`"""
    task: str = ""
    """task name (default: the one recorded in the demos); evaluation runs this task"""
    method: str = "vitas"
    """observation encoder: any registered method (`vitas methods list`), e.g. vitas, m3l, dp-cnn"""
    method_options: tuple[str, ...] = ()
    """options of the method as key=value, applied over the preset's (e.g. k=5 lam=0.1)"""
    preset: Literal["cpu", "paper"] = "cpu"
    """the method's preset options: 'cpu' (small networks) or 'paper' (the paper's sizes)"""
    policy_options: tuple[str, ...] = ()
    """Diffusion Policy options as key=value (horizon, n_obs_steps, n_action_steps, down_dims,
    num_inference_steps, inference, ...; see vitas.il.policy.DiffusionPolicyConfig)"""
    env_options: tuple[str, ...] = ()
    """task options for evaluation as key=value, over those recorded with the demos"""
    seed: int = 1
    """seed of weights, noise and batch order"""
    epochs: int = 100
    """passes over the training windows (the paper: 1000)"""
    max_updates: int = 0
    """stop after this many updates (0 = epochs decide)"""
    batch_size: int = 64
    """minibatch size (at most the number of windows)"""
    lr: float = 1e-4
    """AdamW learning rate"""
    weight_decay: float = 1e-6
    """AdamW weight decay"""
    warmup_updates: int = 500
    """linear LR warm-up (capped at 10% of the run), then cosine decay to 0 at the last update"""
    grad_clip: float = 1.0
    """max gradient norm"""
    ema_power: float = 0.75
    """EMA warm-up power (decay = 1 - (1 + step) ** -power, at most 0.9999)"""
    log_every: int = 50
    """updates between metrics records"""
    val_episodes: int = 0
    """hold out the last N demonstrations: never trained on (nor used for the normaliser), their
    windows scored as val/loss_diffusion at every metrics record (fixed noise and steps)"""
    checkpoint_every: int = 1000
    """updates between checkpoints (one more at the end)"""
    keep_checkpoints: int = 3
    """checkpoints kept on disk"""
    run_dir: str | None = None
    """run folder; default: <runs-root>/<task>__dp-<method>__s<seed>__<UTC time>"""
    runs_root: str = "runs"
    """parent of the default run folder"""
    device: str = "auto"
    """torch device: auto (CUDA, else MPS, else CPU), cpu, cuda, cuda:N, mps"""
    torch_threads: int = 0
    """torch intra-op threads (0: torch's default)"""

    def __post_init__(self) -> None:
        for name in ("method_options", "policy_options", "env_options"):
            setattr(self, name, tuple(getattr(self, name)))
        check(isinstance(self.demos, str) and bool(self.demos), "demos", self.demos, "a demos.zarr folder")
        check(isinstance(self.method, str) and bool(self.method), "method", self.method, "a method name")
        method_info(self.method)  # ValueError listing the registered methods
        check(self.preset in ("cpu", "paper"), "preset", self.preset, "cpu | paper")
        for name in ("epochs", "batch_size", "log_every", "checkpoint_every", "keep_checkpoints"):
            check_int(name, getattr(self, name), lo=1)
        for name in ("max_updates", "warmup_updates", "torch_threads", "val_episodes"):
            check_int(name, getattr(self, name), lo=0)
        check_int("seed", self.seed)
        check_float("lr", self.lr, lo=0, lo_open=True)
        check_float("weight_decay", self.weight_decay, lo=0)
        check_float("grad_clip", self.grad_clip, lo=0, lo_open=True)
        check_float("ema_power", self.ema_power, lo=0, lo_open=True)
        parse_kv(self.env_options, "env_options")
        self.policy_config()  # validates the method and policy options

    # --- derived values --------------------------------------------------------------------
    @property
    def method_kwargs(self) -> dict[str, Any]:
        """The preset's options for this method, updated by ``method_options``."""
        return {**preset_options(self.preset, self.method), **parse_kv(self.method_options, "method_options")}

    @property
    def env_kwargs(self) -> dict[str, Any]:
        return parse_kv(self.env_options, "env_options")

    def policy_config(self) -> DiffusionPolicyConfig:
        kw = parse_kv(self.policy_options, "policy_options")
        unknown = sorted(set(kw) - set(_POLICY_FIELDS))
        if unknown:
            raise ValueError(f"unknown policy option(s) {unknown}; valid: {sorted(_POLICY_FIELDS)} "
                             "(the method is --method / --method-options)")
        if "down_dims" in kw:
            check(isinstance(kw["down_dims"], list), "down_dims", kw["down_dims"], "a list of ints, e.g. [64,128,256]")
            kw["down_dims"] = tuple(kw["down_dims"])
        return DiffusionPolicyConfig(method=self.method, method_options=self.method_kwargs, **kw)

    def to_dict(self) -> dict[str, Any]:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainILConfig:
        return config_from_dict(cls, d, "train-il config")


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------
def parse_args(argv: list[str]) -> tuple[TrainILConfig | None, argparse.Namespace | None]:
    """(config, None) for a new run, (None, resume args) for ``--resume RUN_DIR [--device D]``."""
    if any(a == "--resume" or a.startswith("--resume=") for a in argv):
        p = argparse.ArgumentParser(prog=f"{PROG} --resume", description="continue a run")
        p.add_argument("--resume", required=True, metavar="RUN_DIR", help="run folder to continue")
        p.add_argument("--device", default=None, help="override the device")
        return None, p.parse_args(argv)
    return parse_cli(TrainILConfig, argv, prog=PROG, description=__doc__.split("\n")[0]), None


# ---------------------------------------------------------------------------------------------
# trainer
# ---------------------------------------------------------------------------------------------
def demo_shapes(buf: Any) -> PolicyShapes:
    """What the policy is built for, from a demos buffer (every camera, touch, proprio it has)."""
    return PolicyShapes(
        action_dim=buf.step_shape("action")[0], image_size=buf.step_shape("rgb")[0],
        tactile=buf.step_shape("tactile") if "tactile" in buf.keys else None,
        tactile_channels=int(buf.attrs.get("tactile_channels", 3)),
        proprio_dim=buf.step_shape("proprio")[0] if "proprio" in buf.keys else 0,
        cameras=tuple(k for k in IMAGE_KEYS if k != "rgb" and k in buf.keys),
    )


class ILTrainer:
    """Holds data, policy, optimiser, EMA and counters; ``state()`` / ``load()`` for checkpoints."""

    def __init__(self, cfg: TrainILConfig, device: torch.device) -> None:
        self.cfg, self.device = cfg, device
        if cfg.torch_threads:
            torch.set_num_threads(cfg.torch_threads)
        pcfg = cfg.policy_config()
        buf = open_demos(cfg.demos, require=("action", "rgb"))
        self.demo_attrs = buf.attrs
        self.task = cfg.task or buf.attrs.get("task", "")
        self.env_options = {**buf.attrs.get("env_options", {}), **cfg.env_kwargs}
        # every task option as the demos were recorded, the given ones on top (stores from
        # before 2026-12-21 have no record: then the options as they resolve now)
        self.task_options: dict[str, Any] | None = None
        if self.task in list_tasks():
            now = recorded_options(self.task, **self.env_options)
            record = buf.attrs.get("task_options")
            self.task_options = ({**record, **{k: now[k] for k in cfg.env_kwargs if k in now}}
                                 if isinstance(record, dict) else now)
        shapes = demo_shapes(buf)
        size = self.env_options.get("image_size", shapes.image_size)
        check(size == shapes.image_size, "env_options image_size", size,
              f"{shapes.image_size} (the image size of the demos)")
        torch.manual_seed(cfg.seed)
        self.policy = DiffusionPolicy(pcfg, shapes).to(device)
        n_val = cfg.val_episodes
        check(n_val < buf.n_episodes, "val_episodes", n_val,
              f"fewer than the {buf.n_episodes} demonstrations (some must remain for training)")
        if pcfg.action_mode == "abs_pos":
            check_abs_pos_task(self.task)
        windows = (buf, self.policy.obs_keys, pcfg.horizon, pcfg.n_obs_steps, pcfg.n_action_steps)
        mode = {"action_mode": pcfg.action_mode}
        self.dataset = DemoSequenceDataset(*windows, episodes=range(buf.n_episodes - n_val), **mode)
        self.val_batches: list[dict[str, Any]] = []
        if n_val:
            val = DemoSequenceDataset(*windows, episodes=range(buf.n_episodes - n_val, buf.n_episodes),
                                      **mode)
            pick = np.linspace(0, len(val) - 1, min(len(val), VAL_WINDOWS)).round().astype(int)
            chunk = min(cfg.batch_size, len(pick))
            self.val_batches = [
                torch.utils.data.default_collate([val[int(i)] for i in pick[j : j + chunk]])
                for j in range(0, len(pick) - chunk + 1, chunk)
            ]
        self.policy.fit_normalizer(self.dataset.normalizer_data())
        n = len(self.dataset)
        self.batch_size = min(cfg.batch_size, n)
        self.policy.method.check_minibatch_size(self.batch_size)  # e.g. ViTaS: K <= batch
        self.batches_per_epoch = max(1, n // self.batch_size)
        total = cfg.epochs * self.batches_per_epoch
        self.total_updates = min(total, cfg.max_updates) if cfg.max_updates else total
        self.opt = make_optimizer(self.policy, cfg.lr, cfg.weight_decay)
        # DP's schedule (diffusers): lr * u / W in the warm-up, then cosine to 0 at the last
        # update; W is capped at 10% of the updates so that short runs still reach the cosine part
        self.warmup = min(cfg.warmup_updates, max(1, self.total_updates // 10))
        self.sched = get_cosine_schedule_with_warmup(self.opt, self.warmup, self.total_updates)
        self.ema = make_ema(self.policy, power=cfg.ema_power)
        self.update = 0

    # -- data order: a pure function of (seed, epoch) so resume lands on the same batch ----------
    def batch(self, update: int) -> dict[str, Any]:
        epoch, b = divmod(update, self.batches_per_epoch)
        perm = epoch_order(
            self.dataset.index,
            np.random.default_rng([self.cfg.seed, epoch]),
            self.policy.method.minibatch_segment(),  # >0: the time-contrastive ablation
        )
        idx = perm[b * self.batch_size : (b + 1) * self.batch_size]
        return torch.utils.data.default_collate([self.dataset[int(i)] for i in idx])

    @torch.no_grad()
    def val_loss(self) -> float:
        """Mean diffusion loss over the held-out windows (``val_episodes``), raw weights, eval mode.

        Noise and diffusion steps come from a fixed seed inside ``torch.random.fork_rng``, so the
        number is comparable across updates and the training RNG stream (and resume) is untouched."""
        devices = [self.device] if self.device.type == "cuda" else []
        self.policy.eval()
        try:
            with torch.random.fork_rng(devices=devices):
                torch.manual_seed(VAL_SEED)
                losses = [self.policy.compute_loss(b)[1]["losses/loss_diffusion"] for b in self.val_batches]
        finally:
            self.policy.train()
        return float(np.mean(losses))

    def state(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        tensors = prefixed("model", self.policy.state_dict())
        tensors.update(prefixed("ema", ema_tensors(self.policy, self.ema)))
        opt_t, opt_js = optimizer_state(self.opt)
        rng_t, rng_js = rng_state()
        tensors.update(opt_t)
        tensors.update(rng_t)
        meta = {
            "policy": self.policy.config_dict(), "train_config": self.cfg.to_dict(), "task": self.task,
            "method": self.cfg.method, "method_options": self.policy.config.method_options,
            "demos": str(self.cfg.demos), "env_options": self.env_options,
            "task_options": self.task_options,
            "update": self.update, "ema_step": int(self.ema.optimization_step),
            "optim": opt_js, "rng": rng_js, "total_updates": self.total_updates,
        }
        return tensors, meta

    def load_state(self, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> int:
        """Restore from a checkpoint's (tensors, meta) (``TrainingRun.resume``); returns its update."""
        load_module_state(self.policy, unprefixed("model", tensors), "diffusion policy")
        load_ema_tensors(self.policy, self.ema, unprefixed("ema", tensors), meta["ema_step"])
        load_optimizer_state(self.opt, tensors, meta["optim"])
        restore_rng_state(tensors, meta["rng"])
        self.update = int(meta["update"])
        self.sched.last_epoch = self.update  # the LR of update `self.update`, as if stepped
        for g, lr0, f in zip(self.opt.param_groups, self.sched.base_lrs, self.sched.lr_lambdas):
            g["lr"] = lr0 * f(self.update)
        return self.update

    def save(self, run: TrainingRun) -> Path:
        """Checkpoint the current update into ``run`` (atomic; older ones pruned)."""
        return run.save(self.update, *self.state())

    def train(self, run: TrainingRun) -> dict[str, Any]:
        cfg = self.cfg
        bar = tqdm(total=self.total_updates, initial=self.update, unit="upd",
                   desc=f"dp-{cfg.method} {self.task}", disable=not sys.stderr.isatty())
        acc: dict[str, list[float]] = {}
        t_last, n_last = time.perf_counter(), self.update
        last: dict[str, Any] = {}
        self.policy.train()
        try:
            with run.session():
                if self.update == 0:
                    self.save(run)
                while self.update < self.total_updates:
                    batch = self.batch(self.update)
                    _, info = update_step(self.policy, self.opt, batch, self.update + 1,
                                          cfg.grad_clip, ema=self.ema, sched=self.sched)
                    self.update += 1
                    for k, v in info.items():
                        acc.setdefault(k, []).append(v)
                    bar.update(1)
                    if self.update % cfg.log_every == 0 or self.update == self.total_updates:
                        now = time.perf_counter()
                        rec = {"step": self.update, "epoch": self.update / self.batches_per_epoch,
                               **{k: float(np.mean(v)) for k, v in acc.items()},
                               "charts/lr": self.opt.param_groups[0]["lr"],
                               "charts/ema_decay": float(self.ema.cur_decay_value or 0.0),
                               "perf/updates_per_s": (self.update - n_last) / max(now - t_last, 1e-9)}
                        if self.val_batches:
                            rec["val/loss_diffusion"] = self.val_loss()
                        run.log(rec)
                        bar.set_postfix(loss=f"{rec['losses/loss_diffusion']:.4f}")
                        acc, t_last, n_last, last = {}, now, self.update, rec
                    if self.update % cfg.checkpoint_every == 0 and self.update < self.total_updates:
                        self.save(run)
                final = self.save(run)
        finally:
            bar.close()
        panels = [("losses/loss_diffusion", "diffusion loss"), ("losses/total", "total loss")]
        if self.val_batches:
            panels.append(("val/loss_diffusion", "held-out diffusion loss"))
        plot_curve(run.metrics.path, run.folder.curve_path, panels=panels,
                   title=f"DP ({cfg.method}) on {self.task}", xlabel="updates")
        return {"run": str(run.path), "checkpoint": str(final), "updates": self.update, **last}


def run_training(cfg: TrainILConfig | None, resume: argparse.Namespace | None = None) -> dict[str, Any]:
    """Train (a new run from ``cfg``, or continue ``resume.resume``); returns a summary dict."""
    kw: dict[str, Any] = {"kind": POLICY_KIND, "resume_command": "vitas train-il --resume"}
    if resume is not None:
        saved = RunFolder.open(resume.resume).read_config()
        if resume.device is not None:
            saved["device"] = resume.device
        cfg = TrainILConfig.from_dict(saved)
        trainer = ILTrainer(cfg, pick_device(cfg.device))
        run = TrainingRun.open(resume.resume, keep=cfg.keep_checkpoints, **kw)
        run.resume(trainer.load_state)
    else:
        assert cfg is not None
        trainer = ILTrainer(cfg, pick_device(cfg.device))
        run_dir = Path(cfg.run_dir) if cfg.run_dir else default_run_dir(
            cfg.runs_root, trainer.task or "demos", f"dp-{cfg.method}", cfg.seed
        )
        run = TrainingRun.create(run_dir, {**cfg.to_dict(), "task": trainer.task},
                                 keep=cfg.keep_checkpoints, **kw)
    return trainer.train(run)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        cfg, resume = parse_args(argv)
        print(json.dumps(run_training(cfg, resume)))
        return 0

    return run_command(PROG, body, resume_hint=RESUME_HINT)
