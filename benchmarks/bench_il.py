"""Diffusion Policy benchmarks: training updates/s per observation encoder (a registered method), inference latency per chunk.

  python benchmarks/bench_il.py                     # train-il's defaults (cpu preset), CPU, 1 thread (figures: docs/benchmarks.md)
  python benchmarks/bench_il.py --preset paper      # the methods' paper-size networks
  python benchmarks/bench_il.py --threads 1 --batch 64 --train-iters 5 --repeats 10

Inputs are synthetic tensors with the task shapes (64x64 cameras, 2 tactile pads of 3x32x32,
9-D proprio, 7-D action; the policy is built as `vitas train-il` builds it for demonstrations with
the three cameras: every method sees the head camera, the DP encoders also the extra two); every number is the median over ``--repeats`` timed calls after a
warm-up. Latency is one ``predict_action`` (observation encoder once + the denoising loop) at
batch 1: DDIM 16 steps, DDIM 8 steps and DDPM 100 steps. The machine line
(benchmarks/_machine.py, measured with the benchmark's torch threads) heads the table and the
JSON; --no-yardstick skips its timed part.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import torch
from _machine import add_machine_args, machine_line

from vitas.il.policy import (
    CAMERAS,
    SAMPLER_RUNTIMES,
    DiffusionPolicy,
    DiffusionPolicyConfig,
    PolicyShapes,
    make_ema,
    make_optimizer,
    update_step,
)
from vitas.methods.registry import preset_options

SHAPES = PolicyShapes(
    action_dim=7,
    image_size=64,
    tactile=(6, 32, 32),
    tactile_channels=3,
    proprio_dim=9,
    cameras=CAMERAS[1:],
)


def batch(b: int, horizon: int = 16, device: str = "cpu") -> dict:
    g = torch.Generator().manual_seed(0)
    obs = {
        k: torch.randint(0, 256, (b, 2, 64, 64, 3), dtype=torch.uint8, generator=g) for k in CAMERAS
    }
    obs["tactile"] = torch.randn(b, 2, 6, 32, 32, generator=g)
    obs["proprio"] = torch.randn(b, 2, 9, generator=g)
    return {
        "obs": {k: v.to(device) for k, v in obs.items()},
        "action": (torch.rand(b, horizon, 7, generator=g) * 2 - 1).to(device),
    }


def timed(fn, repeats: int) -> tuple[float, float]:
    """(median, minimum) seconds per call; the minimum is the least disturbed by other load."""
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts)


def bench(method: str, args: argparse.Namespace) -> dict:
    torch.manual_seed(0)
    opts = preset_options(args.preset, method)  # as `vitas train-il --preset P` builds it
    p = DiffusionPolicy(DiffusionPolicyConfig(method=method, method_options=opts), SHAPES).to(args.device)
    n_params = sum(q.numel() for q in p.parameters())
    # the trainer's own update (vitas.il.train): fused AdamW, gradient clip, EMA step
    opt = make_optimizer(p, lr=1e-4, weight_decay=1e-6)
    ema = make_ema(p)
    tb = batch(args.batch, device=args.device)

    def train_step():
        update_step(p, opt, tb, 1, grad_clip=1.0, ema=ema)

    p.train()
    t_train = timed(train_step, args.train_iters)[0] if args.train_iters else float("nan")
    p.eval()
    ob = {k: v[:1] for k, v in batch(1, device=args.device)["obs"].items()}
    lat = {}
    for name, kw, reps in (
        ("ddim16", {"inference": "ddim", "num_inference_steps": 16}, args.repeats),
        ("ddim8", {"inference": "ddim", "num_inference_steps": 8}, args.repeats),
        ("ddpm100", {"inference": "ddpm"}, max(3, args.repeats // 3)),
    ):
        med, best = timed(lambda kw=kw: p.predict_action(ob, runtime=args.runtime, **kw), reps)
        lat[name], lat[name + "_min"] = 1e3 * med, 1e3 * best
    return {
        "method": method,
        "params_M": n_params / 1e6,
        "train_updates_per_s": 1.0 / t_train,
        "batch": args.batch,
        **{f"latency_ms_{k}": v for k, v in lat.items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (0 = torch default; 1 is faster on a loaded 2-core machine)",
    )
    ap.add_argument("--batch", type=int, default=64, help="training batch size (DP: 64)")
    ap.add_argument("--train-iters", type=int, default=3, help="timed training updates (0 = skip)")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--device", default="cpu")
    ap.add_argument(
        "--methods",
        "--encoders",
        dest="methods",
        default="vitas,dp-cnn,dp-transformer",
        help="observation encoders: comma-separated registered method names",
    )
    ap.add_argument(
        "--preset", default="cpu", choices=("cpu", "paper"),
        help="the methods' preset options, as `vitas train-il --preset` (default cpu, as train-il)",
    )
    ap.add_argument("--runtime", default="auto", choices=SAMPLER_RUNTIMES,
                    help="what runs the sampler's U-Net step (DiffusionPolicy.sampler_runtime)")
    ap.add_argument("--out", default="", help="also write the markdown table to this file")
    add_machine_args(ap)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    machine = machine_line(yardstick=not args.no_yardstick)
    rows = [bench(e, args) for e in args.methods.split(",")]
    dev = (
        torch.cuda.get_device_name(0)
        if args.device.startswith("cuda")
        else platform.processor() or platform.machine()
    )
    head = (
        f"{machine['line']}\n\n"
        f"Device: {args.device} ({dev}), torch {torch.__version__}, {torch.get_num_threads()} threads; "
        f"methods' {args.preset} preset, U-Net down_dims {DiffusionPolicyConfig().down_dims}, sampler runtime "
        f"{args.runtime}; median (minimum) over "
        f"{args.repeats} calls, batch 1.\n\n"
    )
    lines = [
        (
            f"| method | params (M) | train updates/s (batch {args.batch}) | DDIM 16 ms (min) | "
            "DDIM 8 ms (min) | DDPM 100 ms (min) |"
        ),
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lat = " | ".join(
            f"{r[f'latency_ms_{k}']:.0f} ({r[f'latency_ms_{k}_min']:.0f})"
            for k in ("ddim16", "ddim8", "ddpm100")
        )
        lines.append(
            f"| {r['method']} | {r['params_M']:.1f} | {r['train_updates_per_s']:.2f} | {lat} |"
        )
    text = head + "\n".join(lines) + "\n"
    print(text)
    print(json.dumps({"machine": machine, "rows": rows}))
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
