"""PPO training benchmarks on the default task (insertion-easy), figures for docs/benchmarks.md.

  python benchmarks/bench_train.py                       # everything, ~5-10 min on 2 loaded cores
  python benchmarks/bench_train.py --only update,flops   # a subset
  python benchmarks/bench_train.py --markdown /tmp/bench_train.md   (figures go into docs/benchmarks.md)

Sections (each prints a table row; --markdown writes them all with the command line):
  raw      vectorised env steps/s with random actions (sync, cpu preset's num_envs)
  train    ViTaS training env steps/s INCLUDING updates: cpu preset (2 iterations), and the paper
           preset's update (8 minibatches of 512 over a 4096-sample rollout, i.e. 1 of its 10
           epochs, timed and extrapolated to 10 epochs); ratio to raw
  parts    where one ViTaS minibatch update's time goes (vision / tactile encoder, CVAE, Adam),
           and what each speed choice saves: channels-last vs planar image input, cvae_batch=32,
           fused vs per-tensor Adam
  flops    one minibatch update (method + actor-critic, forward + backward + Adam) counted by
           torch.utils.flop_counter.FlopCounterMode, achieved FLOP/s vs a plain conv stack of
           similar FLOPs timed the same way
  update   ViTaS minibatch update vs a plain PPO update with the same encoders ('cnn' method:
           no contrastive term, no CVAE); target <= 1.5x
  sb3      Stable-Baselines3 PPO (MultiInputPolicy / CombinedExtractor: NatureCNN on the stacked
           image, flattened touch + proprio) on the same envs; our training steps/s vs its, for
           ViTaS and for our PPO with plain CNN encoders ('cnn', like for like)
  memory   peak resident memory (ru_maxrss) of a `vitas train` subprocess with the defaults
  compile  torch.compile (inductor) of the vision encoder, the tactile encoder and the CVAE
           losses against eager on the same weights and inputs: compile seconds, forward +
           backward ms per minibatch, largest output difference (needs a C++ compiler)

The machine line (benchmarks/_machine.py, with --precision and --threads applied) comes first and
goes into the --markdown file; --no-yardstick skips its timed part. Slow-machine emulation on
an AMX machine: `taskset -c 0 python benchmarks/bench_train.py --precision fp32 ...` (see
benchmarks/_machine.py).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _machine import add_machine_args, machine_line
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from vitas.config import parse_kv
from vitas.device import pick_precision
from vitas.envs.vector import make_vector_env, task_env_fns
from vitas.nets.encoders import rgb_to_float
from vitas.rl.agent import build_agent, env_spec
from vitas.rl.config import preset_config
from vitas.rl.ppo import PPOHyper, Rollout, ppo_update
from vitas.rl.train import Trainer, _obs_buffer
from vitas.runs import TrainingRun

TASK = "insertion-easy"
PRECISION = "auto"  # encoder compute precision of every vitas config here (--precision)
THREADS = 2  # torch threads of every training run here (--threads)
METHOD_OPTIONS: tuple[str, ...] = ()  # --method-options of the ViTaS training runs
ENV_OPTIONS: tuple[str, ...] = ()  # --env-options of every training run (sections train, sb3)
TRAIN_OPTIONS: dict[str, object] = {}  # --train-options of every training run (section train)
ROWS: list[tuple[str, str, str]] = []  # (section, measurement, value)


def _dtype_name() -> str:
    return str(pick_precision(PRECISION, torch.device("cpu")) or torch.float32).replace(
        "torch.", ""
    )


def row(section: str, what: str, value: str) -> None:
    ROWS.append((section, what, value))
    print(f"[{section}] {what}: {value}", flush=True)


def bench_raw(num_envs: int, steps: int) -> float:
    envs = make_vector_env(task_env_fns(TASK, num_envs, 0, 4, {}), "sync")
    try:
        envs.reset(seed=list(range(num_envs)))
        act = envs.single_action_space
        for _ in range(5):
            envs.step(np.random.uniform(-1, 1, (num_envs, *act.shape)).astype(np.float32))
        t = time.perf_counter()
        n = 0
        while n < steps:
            envs.step(np.random.uniform(-1, 1, (num_envs, *act.shape)).astype(np.float32))
            n += num_envs
        sps = n / (time.perf_counter() - t)
    finally:
        envs.close()
    row("raw", f"random actions, {num_envs} sync envs", f"{sps:.0f} steps/s")
    return sps


def bench_train_cpu(
    iterations: int, method: str = "vitas", env_options: tuple[str, ...] = ()
) -> float:
    """Env steps/s of a short cpu-preset run; ``env_options`` as ``vitas train --env-options``."""
    base = preset_config("cpu")
    cfg = preset_config(
        "cpu",
        method=method,
        progress=False,
        eval_episodes=0,
        device="cpu",
        precision=PRECISION,
        torch_threads=THREADS,
        method_options=METHOD_OPTIONS if method == "vitas" else (),
        total_steps=base.batch_size * iterations,
        checkpoint_every=10**9,
        env_options=(*ENV_OPTIONS, *env_options),
        **TRAIN_OPTIONS,
    )
    tr = Trainer(cfg, torch.device("cpu"))
    try:
        with tempfile.TemporaryDirectory() as d:
            run = TrainingRun.create(Path(d) / "run", cfg.to_dict(), kind="ppo",
                                     keep=cfg.keep_checkpoints + 1)
            t = time.perf_counter()
            tr.train(run)
            wall = time.perf_counter() - t
            recs = run.metrics.read()
    finally:
        tr.close()
    sps = cfg.total_steps / wall
    roll = statistics.mean(r["perf/rollout_s"] for r in recs)
    upd = statistics.mean(r["perf/update_s"] for r in recs)
    opts = f" {' '.join(cfg.method_options)}" if cfg.method_options else ""
    env = (*ENV_OPTIONS, *env_options)
    opts += f", env {' '.join(env)}" if env else ""
    row(
        "train",
        f"cpu preset, method {method}{opts} ({cfg.num_envs}x{cfg.num_steps}, mb "
        f"{cfg.minibatch_size}, {cfg.update_epochs} epochs), {iterations} iterations",
        f"{sps:.0f} steps/s (rollout {roll:.1f} s + update {upd:.1f} s per {cfg.batch_size} steps)",
    )
    return sps


def _fake_rollout(spec, action_dim: int, n: int) -> Rollout:
    g = torch.Generator().manual_seed(0)
    obs = {}
    if spec.rgb:
        obs["rgb"] = torch.randint(0, 255, (n, *spec.rgb), dtype=torch.uint8, generator=g)
    if spec.tactile:
        obs["tactile"] = torch.randn((n, *spec.tactile), generator=g)
    if spec.proprio:
        obs["proprio"] = torch.randn((n, *spec.proprio), generator=g)
    z = torch.zeros(n)
    return Rollout(
        obs,
        torch.randn(n, action_dim, generator=g),
        z - 3.0,
        z,
        torch.randn(n, generator=g),
        torch.randn(n, generator=g),
        torch.arange(n) % 32,
        torch.arange(n) // 32,
        torch.zeros(n, dtype=torch.long),
    )


def _spec():
    envs = make_vector_env(task_env_fns(TASK, 1, 0, 4, {}), "sync")
    try:
        return env_spec(envs)
    finally:
        envs.close()


def bench_paper_update(raw_sps: float) -> None:
    spec, adim = _spec()
    cfg = preset_config("paper", device="cpu", precision=PRECISION)
    method, policy = build_agent(
        cfg.method, cfg.method_kwargs, spec, adim, cfg, torch.device("cpu")
    )
    opt = torch.optim.Adam([*method.parameters(), *policy.parameters()], lr=cfg.learning_rate)
    ro = _fake_rollout(spec, adim, cfg.batch_size)
    hp = PPOHyper(update_epochs=1, minibatch_size=cfg.minibatch_size)
    t = time.perf_counter()
    ppo_update(method, policy, opt, ro, hp, 0, torch.device("cpu"))
    epoch_s = time.perf_counter() - t
    update_s = epoch_s * cfg.update_epochs
    roll_s = cfg.batch_size / raw_sps  # rollout at least as slow as the raw envs
    row(
        "train",
        "paper preset update (paper-size ViTaS, 8 x 512 minibatches = 1 epoch of 4096)",
        f"{epoch_s:.1f} s per epoch -> {update_s:.0f} s per 10-epoch update -> "
        f"<= {cfg.batch_size / (update_s + roll_s):.1f} steps/s",
    )


def _update_cost(
    method_name: str, opts: dict, spec, adim: int, mb: int, reps: int
) -> tuple[float, float]:
    """(median seconds, FLOPs) of one minibatch update: forward + backward + Adam step."""
    cfg = preset_config(
        "cpu", method=method_name, minibatch_size=mb, device="cpu", precision=PRECISION
    )
    method, policy = build_agent(method_name, opts, spec, adim, cfg, torch.device("cpu"))
    opt = torch.optim.Adam([*method.parameters(), *policy.parameters()], lr=1e-4, fused=True)  # as the trainer
    ro = _fake_rollout(spec, adim, mb)
    hp = PPOHyper(update_epochs=1, minibatch_size=mb)
    ppo_update(method, policy, opt, ro, hp, 0, torch.device("cpu"))  # warm-up
    with FlopCounterMode(display=False) as fc:
        ppo_update(method, policy, opt, ro, hp, 1, torch.device("cpu"))
    flops = fc.get_total_flops()
    ts = []
    for i in range(reps):
        t = time.perf_counter()
        ppo_update(method, policy, opt, ro, hp, 2 + i, torch.device("cpu"))
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), flops


def _conv_stack_cost(flops_target: float, mb: int, reps: int) -> tuple[float, float]:
    """A plain conv stack (12x64x64 input, 3 strided convs + 1x1, Linear), ~flops_target FLOPs."""
    best = None
    for w in (8, 12, 16, 24, 32, 48, 64, 96):
        net = nn.Sequential(
            nn.Conv2d(12, w, 4, 2, 1),
            nn.ReLU(),
            nn.Conv2d(w, 2 * w, 4, 2, 1),
            nn.ReLU(),
            nn.Conv2d(2 * w, 4 * w, 4, 2, 1),
            nn.ReLU(),
            nn.Conv2d(4 * w, 4 * w, 1),
            nn.Flatten(),
            nn.Linear(4 * w * 64, 128),
        )
        x = torch.rand(mb, 12, 64, 64)
        opt = torch.optim.Adam(net.parameters())
        with FlopCounterMode(display=False) as fc:
            net(x).pow(2).mean().backward()
        f = fc.get_total_flops()
        if best is None or abs(np.log(f / flops_target)) < abs(np.log(best[1] / flops_target)):
            best = (net, f, opt, x)
    net, f, opt, x = best
    dtype = pick_precision(PRECISION, torch.device("cpu"))  # the same precision as ViTaS's convs
    ts = []
    for i in range(reps + 1):
        t = time.perf_counter()
        opt.zero_grad()
        with torch.autocast("cpu", dtype=dtype, enabled=dtype is not None):
            y = net(x)
        y.float().pow(2).mean().backward()
        opt.step()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts[1:]), f


def bench_flops_and_update(reps: int, do_flops: bool, do_update: bool) -> None:
    spec, adim = _spec()
    cfg = preset_config("cpu")
    mb = cfg.minibatch_size
    vitas_s, vitas_f = _update_cost("vitas", cfg.method_kwargs, spec, adim, mb, reps)
    if do_flops:
        conv_s, conv_f = _conv_stack_cost(vitas_f, mb, reps)
        ours, plain = vitas_f / vitas_s / 1e9, conv_f / conv_s / 1e9
        row(
            "flops",
            f"ViTaS (cpu preset sizes) update, minibatch {mb}",
            f"{vitas_f / 1e9:.1f} GFLOP in {vitas_s:.2f} s = {ours:.1f} GFLOP/s",
        )
        row(
            "flops",
            "plain conv stack of similar FLOPs, same minibatch",
            f"{conv_f / 1e9:.1f} GFLOP in {conv_s:.2f} s = {plain:.1f} GFLOP/s "
            f"(ViTaS reaches {100 * ours / plain:.0f}% of it)",
        )
    if do_update:
        plain_opts = {"encoder_size": cfg.method_kwargs.get("encoder_size", "paper")}
        cnn_s, _ = _update_cost("cnn", plain_opts, spec, adim, mb, reps)
        row(
            "update",
            f"ViTaS vs plain PPO update ('cnn', same encoders), minibatch {mb}, {_dtype_name()}",
            f"{vitas_s:.3f} s vs {cnn_s:.3f} s = {vitas_s / cnn_s:.2f}x (target <= 1.5x)",
        )
        half = {**cfg.method_kwargs, "cvae_batch": mb // 2}
        half_s, _ = _update_cost("vitas", half, spec, adim, mb, reps)
        row(
            "update",
            f"... ViTaS with cvae_batch={mb // 2} (L_VAE on half of each minibatch)",
            f"{half_s:.3f} s vs {cnn_s:.3f} s = {half_s / cnn_s:.2f}x",
        )


# SB3's NatureCNN needs images of at least 36 px (its 8x8 stride-4 first conv), and
# insertion-easy renders 32x32 since 2026-12-21: the sb3 section runs SB3 *and* our two rows it
# is compared with at this camera size, so the ratios stay like for like.
SB3_IMAGE_SIZE = 64


def bench_sb3(ours_sps: float | None, iterations: int, cnn_sps: float | None = None) -> None:
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from vitas.envs import make_env

    class ChannelsFirst(gym.ObservationWrapper):
        """rgb [F, H, W, 3] -> [F*3, H, W] uint8 so SB3's CombinedExtractor uses its NatureCNN."""

        def __init__(self, env):
            super().__init__(env)
            sp = dict(env.observation_space.spaces)
            f, h, w, c = sp["rgb"].shape
            sp["rgb"] = gym.spaces.Box(0, 255, (f * c, h, w), np.uint8)
            self.observation_space = gym.spaces.Dict(sp)

        def observation(self, obs):
            obs = dict(obs)
            f, h, w, c = obs["rgb"].shape
            obs["rgb"] = np.ascontiguousarray(obs["rgb"].transpose(0, 3, 1, 2).reshape(f * c, h, w))
            return obs

    cfg = preset_config("cpu")
    venv = VecNormalize(
        DummyVecEnv(
            [lambda i=i: ChannelsFirst(make_env(TASK, 4, seed=i, image_size=SB3_IMAGE_SIZE)) for i in range(cfg.num_envs)]
        ),
        norm_obs=False,
        norm_reward=True,
    )
    model = PPO(
        "MultiInputPolicy",
        venv,
        n_steps=cfg.num_steps,
        batch_size=cfg.minibatch_size,
        n_epochs=cfg.update_epochs,
        learning_rate=cfg.learning_rate,
        verbose=0,
        seed=0,
        device="cpu",
    )
    steps = cfg.batch_size * iterations
    torch.set_num_threads(THREADS)  # the same threads as our runs (a Trainer sets its own)
    t = time.perf_counter()
    model.learn(steps)
    sps = steps / (time.perf_counter() - t)
    venv.close()
    n_params = sum(p.numel() for p in model.policy.parameters())
    msg = f"{sps:.0f} steps/s ({n_params / 1e6:.2f}M params, same rollout/minibatch/epochs)"
    if ours_sps:
        msg += f"; ours (ViTaS) / SB3 = {ours_sps / sps:.2f}x (target >= 1.0x)"
    if cnn_sps:  # like for like: our PPO with plain CNN encoders, no auxiliary loss
        msg += f"; our plain-CNN PPO ('cnn') / SB3 = {cnn_sps / sps:.2f}x"
    row("sb3", f"Stable-Baselines3 PPO MultiInputPolicy, env image_size={SB3_IMAGE_SIZE}", msg)


def _median_ms(fn, reps: int) -> float:
    for _ in range(2):
        fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1e3 * statistics.median(ts)


def bench_parts(reps: int) -> None:
    """Where one ViTaS minibatch update (cpu preset sizes, minibatch 128) goes, forward +
    backward per part, and what each speed choice saves (same weights and inputs both ways)."""
    spec, adim = _spec()
    cfg = preset_config("cpu", device="cpu", precision=PRECISION, torch_threads=THREADS)
    method, policy = build_agent("vitas", cfg.method_kwargs, spec, adim, cfg, torch.device("cpu"))
    mb = cfg.minibatch_size
    ro = _fake_rollout(spec, adim, mb)
    rgb, tac = ro.obs["rgb"], ro.obs["tactile"]

    def fwd_bwd(fn):
        def run():
            method.zero_grad(set_to_none=True)
            with method.autocast():
                out = fn()
            out.float().sum().backward()
        return run

    # a 1024-sample rollout buffer: the trainer's layout (vitas.rl.train._obs_buffer) and the
    # plain [B, F, H, W, 3] one; a minibatch is a random gather from it
    n_roll = cfg.batch_size
    buf = _obs_buffer(n_roll, 1, "rgb", tuple(spec.rgb), torch.uint8)
    buf.copy_(torch.randint(0, 255, buf.shape, dtype=torch.uint8).view(buf.shape))
    buf_flat = buf.reshape(-1, *buf.shape[2:])
    buf_planar = buf_flat.contiguous()
    idx = torch.randperm(n_roll, generator=torch.Generator().manual_seed(0))[:mb]
    x_cl = rgb_to_float(rgb)
    x_planar = x_cl.contiguous()
    vis, tacn = method.vision, method.tactile
    c = torch.randn(mb, method.cvae.projector[0].in_features, requires_grad=True)
    frame = method.current_frame({"rgb": rgb})
    def vision(x):
        return fwd_bwd(lambda: vis.head(vis.trunk(x).flatten(1)))

    parts = {
        "vision encoder, channels-last input (default)": vision(x_cl),
        "vision encoder, planar input (before)": vision(x_planar),
        "uint8 -> float conversion of the image stack": lambda: rgb_to_float(rgb),
        "gather + conversion from the trainer's rollout buffer (default)": (
            lambda: rgb_to_float(buf_flat[idx])
        ),
        "gather + conversion from a [B, F, H, W, 3] buffer (before)": (
            lambda: rgb_to_float(buf_planar[idx])
        ),
        "tactile encoder": fwd_bwd(lambda: tacn(tac)),
        "CVAE, whole minibatch (default)": fwd_bwd(lambda: sum(method.cvae.losses(frame, c)[:2])),
        "CVAE, cvae_batch=32": fwd_bwd(lambda: sum(method.cvae.losses(frame[:32], c[:32])[:2])),
    }
    for name, fn in parts.items():
        row("parts", f"{name}, minibatch {mb}", f"{_median_ms(fn, reps):.1f} ms")
    params = [*method.parameters(), *policy.parameters()]
    for p in params:
        p.grad = torch.randn_like(p)
    for label, kw in (("fused (default)", {"fused": True}), ("per-tensor loop (before)", {})):
        opt = torch.optim.Adam(params, lr=1e-9, **kw)
        row("parts", f"Adam step, {label}, {sum(p.numel() for p in params) / 1e6:.2f}M params",
            f"{_median_ms(opt.step, reps * 5):.1f} ms")
    full, _ = _update_cost("vitas", cfg.method_kwargs, spec, adim, mb, reps)
    row("parts", "the whole minibatch update (ppo_update, 1 minibatch)", f"{1e3 * full:.1f} ms")


def bench_compile(reps: int) -> None:
    """torch.compile (inductor, default mode) against eager, part by part (same weights, inputs)."""
    spec, adim = _spec()
    cfg = preset_config("cpu", device="cpu", precision=PRECISION, torch_threads=THREADS)
    method, _ = build_agent("vitas", cfg.method_kwargs, spec, adim, cfg, torch.device("cpu"))
    mb = cfg.minibatch_size
    ro = _fake_rollout(spec, adim, mb)
    x, tac = rgb_to_float(ro.obs["rgb"]), ro.obs["tactile"]
    frame = method.current_frame({"rgb": ro.obs["rgb"]})
    c = torch.randn(mb, method.cvae.projector[0].in_features)
    vis = method.vision

    def vision_fn(x):
        return vis.head(vis.trunk(x).flatten(1))

    def cvae_fn(frame, c):  # the reparameterisation noise is drawn outside: comparable outputs
        cond = method.cvae.projector(c)
        mu, logvar = method.cvae.encode(frame, cond)
        recon = method.cvae.decode(mu, cond)
        return torch.nn.functional.mse_loss(recon, frame) + (mu.square().sum(1) + logvar.sum(1)).mean()

    parts = {
        "vision encoder": (vision_fn, (x,)),
        "tactile encoder": (method.tactile, (tac,)),
        "CVAE losses": (cvae_fn, (frame, c)),
    }
    for name, (fn, inputs) in parts.items():
        compiled = torch.compile(fn)

        def run(f=fn, inputs=inputs):
            method.zero_grad(set_to_none=True)
            with method.autocast():
                out = f(*inputs)
            out.float().sum().backward()
            return out

        t0 = time.perf_counter()
        try:
            out_c = run(compiled)
        except Exception as e:  # noqa: BLE001 (no C++ toolchain, unsupported op: report it)
            row("compile", name, f"failed: {type(e).__name__}: {str(e).splitlines()[0][:120]}")
            continue
        t_compile = time.perf_counter() - t0
        with torch.no_grad():
            diff = (out_c.float() - fn(*inputs).float()).abs().max().item()
        eager, comp = _median_ms(run, reps), _median_ms(lambda c=compiled: run(c), reps)
        row("compile", f"{name}, minibatch {mb}: eager / compiled (compile {t_compile:.0f} s, "
            f"max |diff| {diff:.1e})", f"{eager:.1f} / {comp:.1f} ms ({eager / comp:.2f}x)")


def bench_memory(iterations: int) -> None:
    cfg = preset_config("cpu")
    with tempfile.TemporaryDirectory() as d:
        cmd = [
            sys.executable,
            "-m",
            "vitas.cli",
            "train",
            "--total-steps",
            str(cfg.batch_size * iterations),
            "--run-dir",
            str(Path(d) / "run"),
            "--eval-episodes",
            "0",
            "--no-progress",
        ]
        subprocess.run(
            cmd, check=True, capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"}
        )
    kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    row(
        "memory",
        f"peak RSS of `vitas train` (cpu preset defaults, {iterations} iterations)",
        f"{kb / 1024**2:.2f} GB (target <= 4 GB)",
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--only", default="raw,train,parts,flops,update,sb3,memory", help="comma-separated sections"
    )
    p.add_argument("--iterations", type=int, default=2, help="training iterations to time")
    p.add_argument("--reps", type=int, default=3, help="timed repeats of minibatch updates")
    p.add_argument(
        "--threads",
        type=int,
        default=preset_config("cpu").torch_threads,
        help="torch threads (default: the cpu preset's)",
    )
    p.add_argument(
        "--method-options", nargs="*", default=[], metavar="K=V",
        help="method options of the ViTaS training runs (section train), e.g. cvae_batch=32",
    )
    p.add_argument(
        "--train-options", nargs="*", default=[], metavar="K=V",
        help="TrainConfig fields of the training runs (section train), e.g. minibatch_size=64",
    )
    p.add_argument(
        "--env-options", nargs="*", default=[], metavar="K=V",
        help="task options of the training runs (sections train, sb3), e.g. tactile_size=32",
    )
    p.add_argument("--markdown", default=None, help="write the table to this file")
    p.add_argument(
        "--precision", default="auto", help="encoder precision of our runs: auto | fp32 | bf16"
    )
    add_machine_args(p)
    args = p.parse_args(argv)
    global PRECISION, THREADS, METHOD_OPTIONS, ENV_OPTIONS
    PRECISION, THREADS = args.precision, args.threads
    METHOD_OPTIONS, ENV_OPTIONS = tuple(args.method_options), tuple(args.env_options)
    TRAIN_OPTIONS.update(parse_kv(args.train_options, "--train-options"))
    torch.set_num_threads(args.threads)
    machine = machine_line(yardstick=not args.no_yardstick, precision=args.precision)
    only = set(args.only.split(","))
    raw = bench_raw(preset_config("cpu").num_envs, 512) if only & {"raw", "train"} else None
    ours = None
    if "train" in only:
        ours = bench_train_cpu(args.iterations)
        row("train", "ratio to raw env throughput", f"{ours / raw:.2f}")
        bench_paper_update(raw)
    if "parts" in only:
        bench_parts(args.reps * 3)
    if only & {"flops", "update"}:
        bench_flops_and_update(args.reps, "flops" in only, "update" in only)
    if "sb3" in only:
        px = (f"image_size={SB3_IMAGE_SIZE}",)
        vitas_px = bench_train_cpu(args.iterations, env_options=px)
        cnn = bench_train_cpu(args.iterations, method="cnn", env_options=px)
        bench_sb3(vitas_px, args.iterations, cnn)
    if "memory" in only:
        bench_memory(args.iterations)
    if "compile" in only:
        bench_compile(args.reps * 3)
    if args.markdown:
        load = os.getloadavg()
        lines = [
            "<!-- written by benchmarks/bench_train.py -->",
            (
                f"Command: `python benchmarks/bench_train.py {' '.join(argv or sys.argv[1:])}` "
                f"(torch {torch.__version__}, {os.cpu_count()} CPUs, {args.threads} torch "
                f"thread(s), precision {args.precision} (encoders in {_dtype_name()}), load "
                f"average at the end {load[0]:.1f})"
            ),
            "",
            machine["line"],
            "",
            "| section | measurement | result |",
            "| --- | --- | --- |",
        ]
        lines += [f"| {s} | {w} | {v} |" for s, w, v in ROWS]
        Path(args.markdown).write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
