"""``vitas train-il``: train a Diffusion Policy on demonstrations.

  vitas train-il --task stack --encoder vitas --demos demos/stack.zarr
  vitas train-il --task stack --encoder cnn --demos demos/stack.zarr --epochs 200 --seed 2
  vitas train-il --resume runs/stack__dp-vitas__s1__20261213-012345
  vitas train-il --help

One update = one minibatch: ``policy.compute_loss`` (diffusion loss, plus lambda * L_CON +
mu * L_VAE for the ViTaS encoder), AdamW (lr 1e-4, betas (0.95, 0.999), wd 1e-6), cosine
schedule with warm-up, gradient clipping, then an EMA update (power 0.75). The normaliser is
fitted on the demonstrations before the first update and saved inside the policy.

Run folder (shared with the RL trainer: ``vitas.runs`` / ``vitas.checkpoint``): config.json,
metrics.jsonl, tb/, checkpoints/step_<update>.{safetensors,json} (weights, EMA weights,
optimizer, LR schedule position, RNG states, counters), curve.png. ``--resume RUN`` continues
from the newest valid checkpoint, at the same batch of the same epoch (epoch orders are a pure
function of the seed and the epoch), with metrics after the checkpoint dropped.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vitas.checkpoint import (
    CheckpointError,
    checkpoint_name,
    latest_checkpoint,
    load_checkpoint,
    load_module_state,
    load_optimizer_state,
    optimizer_state,
    prefixed,
    prune_checkpoints,
    restore_rng_state,
    rng_state,
    save_checkpoint,
    unprefixed,
)
from vitas.device import pick_device
from vitas.il.data import DemoSequenceDataset, open_demos
from vitas.il.policy import (
    ENCODERS,
    POLICY_KIND,
    DiffusionPolicy,
    DiffusionPolicyConfig,
    PolicyShapes,
    ema_tensors,
    load_ema_tensors,
    make_ema,
)
from vitas.runs import RunFolder, default_run_dir, log_scalars, plot_curve


@dataclass
class TrainILConfig:
    """Diffusion Policy training (DP's defaults unless noted)."""

    demos: str = ""
    """demos.zarr folder written by `vitas collect`"""
    task: str = ""
    """task name (default: the one recorded in the demos); evaluation runs this task"""
    encoder: str = "vitas"
    """observation encoder: vitas | cnn | transformer"""
    seed: int = 1
    """seed of weights, noise and batch order"""
    epochs: int = 100
    """passes over the training windows (the paper: 1000)"""
    max_updates: int = 0
    """stop after this many updates (0 = epochs decide)"""
    batch_size: int = 64
    """minibatch size"""
    lr: float = 1e-4
    """AdamW learning rate"""
    weight_decay: float = 1e-6
    """AdamW weight decay"""
    warmup_updates: int = 500
    """linear LR warm-up, then cosine decay to 0 at the last update"""
    grad_clip: float = 1.0
    """max gradient norm"""
    ema_power: float = 0.75
    """EMA warm-up power (decay = 1 - (1 + step) ** -power, at most 0.9999)"""
    log_every: int = 50
    """updates between metrics records"""
    checkpoint_every: int = 1000
    """updates between checkpoints (one more at the end)"""
    keep_checkpoints: int = 3
    """checkpoints kept on disk"""
    run_dir: str = ""
    """run folder (default runs/<task>__dp-<encoder>__s<seed>__<time>)"""
    runs_root: str = "runs"
    """parent of the default run folder"""
    device: str = "auto"
    """auto | cpu | cuda | cuda:N | mps"""
    threads: int = 0
    """torch CPU threads (0 = torch default)"""
    policy: dict[str, Any] = field(default_factory=dict)
    """DiffusionPolicyConfig fields (horizon, down_dims, num_inference_steps, vitas_options...)"""

    def __post_init__(self) -> None:
        def bad(name: str, allowed: str) -> ValueError:
            return ValueError(f"{name}={getattr(self, name)!r} is invalid; allowed: {allowed}")

        if self.encoder not in ENCODERS:
            raise bad("encoder", str(ENCODERS))
        for name in ("epochs", "batch_size", "log_every", "checkpoint_every", "keep_checkpoints"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise bad(name, "an int >= 1")
        for name in ("max_updates", "warmup_updates", "threads"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 0:
                raise bad(name, "an int >= 0")
        if not self.lr > 0:
            raise bad("lr", "a float > 0")
        if not self.grad_clip > 0:
            raise bad("grad_clip", "a float > 0")
        DiffusionPolicyConfig(encoder=self.encoder, **self.policy)  # validates the policy options


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------
def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return {"true": True, "false": False}.get(text.lower(), text)


def _kv(items: list[str], flag: str) -> dict[str, Any]:
    out = {}
    for it in items:
        if "=" not in it:
            raise ValueError(f"{flag} expects KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        out[k.strip()] = _parse_value(v)
    return out


def parse_args(argv: list[str]) -> tuple[TrainILConfig | None, Path | None]:
    d = TrainILConfig.__dataclass_fields__
    p = argparse.ArgumentParser(prog="vitas train-il", description=__doc__.split("\n")[0])
    p.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR")
    for name, f in d.items():
        if name == "policy":
            continue
        flag = "--" + name.replace("_", "-")
        p.add_argument(flag, type=type(f.default) if f.default != "" else str, default=None,
                       help=f"(default {f.default!r})")
    p.add_argument("--policy-option", action="append", default=[], metavar="KEY=VALUE",
                   help="DiffusionPolicyConfig field, e.g. down_dims=[64,128,256] num_inference_steps=8")
    p.add_argument("--vitas-option", action="append", default=[], metavar="KEY=VALUE",
                   help="ViTaSConfig field for --encoder vitas, e.g. encoder_size=small k=10 lam=1.0 mu=0.1")
    a = p.parse_args(argv)
    if a.resume:
        return None, Path(a.resume)
    kw = {n: getattr(a, n) for n in d if n != "policy" and getattr(a, n, None) is not None}
    if not kw.get("demos"):
        p.error("--demos is required (or --resume RUN_DIR)")
    pol = _kv(a.policy_option, "--policy-option")
    vit = _kv(a.vitas_option, "--vitas-option")
    if vit:
        pol["vitas_options"] = {**pol.get("vitas_options", {}), **vit}
    if "down_dims" in pol:
        pol["down_dims"] = tuple(pol["down_dims"])
    return TrainILConfig(**kw, policy=pol), None


# ---------------------------------------------------------------------------------------------
# trainer
# ---------------------------------------------------------------------------------------------
def lr_lambda(warmup: int, total: int):
    """LR factor per update: linear warm-up over ``warmup`` updates, cosine to 0 at ``total``."""

    def f(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        prog = (step - warmup) / max(1, total - warmup)
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, prog)))

    return f


class ILTrainer:
    """Holds data, policy, optimiser, EMA and counters; ``state()`` / ``load()`` for checkpoints."""

    def __init__(self, cfg: TrainILConfig, device: torch.device) -> None:
        self.cfg, self.device = cfg, device
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        pcfg = DiffusionPolicyConfig(encoder=cfg.encoder, **cfg.policy)
        buf = open_demos(cfg.demos, require=("action", *pcfg.obs_keys))
        self.demo_attrs = buf.attrs
        self.task = cfg.task or buf.attrs.get("task", "")
        tac = buf.step_shape("tactile") if "tactile" in buf.keys else None
        shapes = PolicyShapes(
            action_dim=buf.step_shape("action")[0], image_size=buf.step_shape("rgb")[0],
            tactile=tac, tactile_channels=int(buf.attrs.get("tactile_channels", 3)),
            proprio_dim=buf.step_shape("proprio")[0] if "proprio" in buf.keys else 0,
        )
        torch.manual_seed(cfg.seed)
        self.policy = DiffusionPolicy(pcfg, shapes).to(device)
        self.dataset = DemoSequenceDataset(
            buf, self.policy.obs_keys, pcfg.horizon, pcfg.n_obs_steps, pcfg.n_action_steps
        )
        self.policy.fit_normalizer(self.dataset.normalizer_data())
        n = len(self.dataset)
        self.batch_size = min(cfg.batch_size, n)
        self.batches_per_epoch = max(1, n // self.batch_size)
        total = cfg.epochs * self.batches_per_epoch
        self.total_updates = min(total, cfg.max_updates) if cfg.max_updates else total
        self.opt = torch.optim.AdamW(
            self.policy.parameters(), lr=cfg.lr, betas=(0.95, 0.999), weight_decay=cfg.weight_decay
        )
        # warm-up capped at 10% of the updates so that short runs still reach the cosine part
        self.lr_factor = lr_lambda(min(cfg.warmup_updates, max(1, self.total_updates // 10)), self.total_updates)
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, self.lr_factor)
        self.ema = make_ema(self.policy, power=cfg.ema_power)
        self.update = 0

    # -- data order: a pure function of (seed, epoch) so resume lands on the same batch ----------
    def batch(self, update: int) -> dict[str, Any]:
        epoch, b = divmod(update, self.batches_per_epoch)
        perm = np.random.default_rng([self.cfg.seed, epoch]).permutation(len(self.dataset))
        idx = perm[b * self.batch_size : (b + 1) * self.batch_size]
        return torch.utils.data.default_collate([self.dataset[int(i)] for i in idx])

    def state(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        tensors = prefixed("model", self.policy.state_dict())
        tensors.update(prefixed("ema", ema_tensors(self.policy, self.ema)))
        opt_t, opt_js = optimizer_state(self.opt)
        rng_t, rng_js = rng_state()
        tensors.update(opt_t)
        tensors.update(rng_t)
        meta = {
            "policy": self.policy.config_dict(), "train_config": asdict(self.cfg), "task": self.task,
            "demos": str(self.cfg.demos), "env_options": self.demo_attrs.get("env_options", {}),
            "update": self.update, "ema_step": int(self.ema.optimization_step),
            "optim": opt_js, "rng": rng_js, "total_updates": self.total_updates,
        }
        return tensors, meta

    def save(self, folder: Path) -> Path:
        tensors, meta = self.state()
        base = checkpoint_name(folder, self.update)
        save_checkpoint(base, tensors, meta, kind=POLICY_KIND)
        prune_checkpoints(folder, self.cfg.keep_checkpoints, protect=(base,))
        return base

    def load(self, base: Path) -> None:
        tensors, meta = load_checkpoint(base, kind=POLICY_KIND)
        load_module_state(self.policy, unprefixed("model", tensors), "diffusion policy")
        load_ema_tensors(self.policy, self.ema, unprefixed("ema", tensors), meta["ema_step"])
        load_optimizer_state(self.opt, tensors, meta["optim"])
        restore_rng_state(tensors, meta["rng"])
        self.update = int(meta["update"])
        self.sched.last_epoch = self.update  # the LR of update `self.update`, as if stepped
        for g, lr0 in zip(self.opt.param_groups, self.sched.base_lrs):
            g["lr"] = lr0 * self.lr_factor(self.update)

    def train(self, run: RunFolder) -> dict[str, Any]:
        from tqdm import tqdm

        cfg = self.cfg
        ckpt_dir = run.checkpoints_dir
        writer = run.tensorboard(purge_step=self.update + 1 if self.update else None)
        bar = tqdm(total=self.total_updates, initial=self.update, unit="upd",
                   desc=f"dp-{cfg.encoder} {self.task}", disable=not sys.stderr.isatty())
        acc: dict[str, list[float]] = {}
        t_last, n_last = time.perf_counter(), self.update
        last: dict[str, Any] = {}
        self.policy.train()
        try:
            if self.update == 0:
                self.save(ckpt_dir)
            while self.update < self.total_updates:
                batch = self.batch(self.update)
                loss, info = self.policy.compute_loss(batch, update_index=self.update + 1)
                if not torch.isfinite(loss):
                    raise FloatingPointError(
                        f"non-finite loss at update {self.update}: {info}; resume with "
                        f"`vitas train-il --resume {run.path}` after fixing the cause"
                    )
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                gn = torch.nn.utils.clip_grad_norm_(self.policy.parameters(), cfg.grad_clip)
                self.opt.step()
                self.sched.step()
                self.ema.step(self.policy.parameters())
                self.update += 1
                info["charts/grad_norm"] = float(gn)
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
                    run.metrics.append(rec)
                    log_scalars(writer, rec, self.update)
                    bar.set_postfix(loss=f"{rec['losses/loss_diffusion']:.4f}")
                    acc, t_last, n_last, last = {}, now, self.update, rec
                if self.update % cfg.checkpoint_every == 0 and self.update < self.total_updates:
                    self.save(ckpt_dir)
            final = self.save(ckpt_dir)
        finally:
            bar.close()
            if writer is not None:
                writer.close()
        plot_curve(run.metrics.path, run.curve_path,
                   panels=(("losses/loss_diffusion", "diffusion loss"), ("losses/total", "total loss")),
                   title=f"DP ({cfg.encoder}) on {self.task}")
        return {"run": str(run.path), "checkpoint": str(final), "updates": self.update, **last}


def run_training(cfg: TrainILConfig | None, resume: Path | None = None) -> dict[str, Any]:
    """Train (new run from ``cfg``, or continue ``resume``); returns a summary dict."""
    if resume is not None:
        run = RunFolder.open(resume)
        cfg_d = run.read_config()
        cfg_d["policy"] = dict(cfg_d.get("policy", {}))
        if "down_dims" in cfg_d["policy"]:
            cfg_d["policy"]["down_dims"] = tuple(cfg_d["policy"]["down_dims"])
        cfg = TrainILConfig(**{k: v for k, v in cfg_d.items() if k in TrainILConfig.__dataclass_fields__})
        trainer = ILTrainer(cfg, pick_device(cfg.device))
        newest = latest_checkpoint(run.checkpoints_dir, kind=POLICY_KIND)
        if newest is None:
            raise CheckpointError(f"no valid checkpoint in {run.checkpoints_dir} to resume from")
        trainer.load(newest)
        run.metrics.truncate_after(trainer.update)
    else:
        assert cfg is not None
        trainer = ILTrainer(cfg, pick_device(cfg.device))
        run_dir = Path(cfg.run_dir) if cfg.run_dir else default_run_dir(
            cfg.runs_root, trainer.task or "demos", f"dp-{cfg.encoder}", cfg.seed
        )
        run = RunFolder.create(run_dir, {**asdict(cfg), "task": trainer.task})
    return trainer.train(run)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        cfg, resume = parse_args(argv)
        summary = run_training(cfg, resume)
    except KeyboardInterrupt:
        print("vitas train-il: interrupted; `vitas train-il --resume RUN_DIR` continues from the "
              "last checkpoint", file=sys.stderr)
        return 130
    except (ValueError, FloatingPointError) as e:
        print(f"vitas train-il: error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary))
    return 0
