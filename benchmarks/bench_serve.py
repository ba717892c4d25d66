"""Policy server latency: round trip through ``vitas serve`` at batch 1, DDIM 16 and 8 steps.

  python benchmarks/bench_serve.py                         # 1000 requests per setting (figures: docs/benchmarks.md)
  python benchmarks/bench_serve.py --requests 200 --no-yardstick --out serve.json
  python benchmarks/bench_serve.py --runtimes onnx --steps 16      # one setting

The policy is the default Diffusion Policy (``DiffusionPolicyConfig()``, method ``vitas``,
untrained: latency does not depend on the weights) for the real-robot shapes of the paper: one
64x64 head camera, two 16x16x1 tactile pads, 9-D proprio, 7-D actions. It is bundled
(``vitas.policy.save_diffusion_bundle``) and served by a separate ``vitas serve`` process on
127.0.0.1 (``--torch-threads``, default 1); this process is the robot: ``PolicyClient.act`` with
a fresh random observation per request (raw frames, msgpack over WebSocket), timed from send to
decoded reply. Reported per setting: p50 / p99 / max round-trip ms over ``--requests`` requests
after 10 warm-up requests, the server-side inference p50 (the reply's ``inference_ms``), lost
requests, and the 1-minute load average before and after. The machine line
(benchmarks/_machine.py) heads the output; --no-yardstick skips its timed part.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _machine import add_machine_args, machine_line

from vitas.client import PolicyClient
from vitas.il.policy import DiffusionPolicy, DiffusionPolicyConfig, PolicyShapes
from vitas.policy import save_diffusion_bundle

SHAPES = PolicyShapes(action_dim=7, image_size=64, tactile=(2, 16, 16), tactile_channels=1, proprio_dim=9)


def make_bundle(folder: Path, method: str) -> Path:
    torch.manual_seed(0)
    p = DiffusionPolicy(DiffusionPolicyConfig(method=method), SHAPES).eval()
    rng = np.random.default_rng(0)
    p.fit_normalizer({"action": rng.uniform(-1, 1, (100, 7)), "proprio": rng.uniform(-1, 1, (100, 9)),
                      "tactile": rng.uniform(0, 1, (100, 2, 16, 16))})
    return save_diffusion_bundle(p, folder / "bundle")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def connect(port: int, proc: subprocess.Popen, timeout: float = 120.0) -> PolicyClient:
    t0 = time.time()
    while True:
        try:
            return PolicyClient("127.0.0.1", port)
        except OSError:
            if proc.poll() is not None or time.time() - t0 > timeout:
                raise RuntimeError(f"vitas serve did not come up (exit {proc.poll()})") from None
            time.sleep(0.2)


def bench(bundle: Path, steps: int, runtime: str, args: argparse.Namespace) -> dict:
    port = free_port()
    cmd = [sys.executable, "-m", "vitas.cli", "serve", str(bundle), "--port", str(port),
           "--num-inference-steps", str(steps), "--torch-threads", str(args.threads),
           "--runtime", runtime]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        pc = connect(port, proc)
        rng = np.random.default_rng(steps)
        spec = pc.spec()

        def obs() -> dict:
            return {"rgb": rng.integers(0, 256, spec.obs["rgb"].shape, dtype=np.uint8),
                    "tactile": rng.uniform(0, 1, spec.obs["tactile"].shape).astype(np.float32),
                    "proprio": rng.uniform(-1, 1, spec.obs["proprio"].shape).astype(np.float32)}

        pool = [obs() for _ in range(32)]
        for i in range(10):
            pc.act(pool[i])
        load_before = os.getloadavg()[0]
        rtt, inf, lost = [], [], 0
        for i in range(args.requests):
            t0 = time.perf_counter()
            try:
                a = pc.act(pool[i % len(pool)])
            except Exception:  # noqa: BLE001 - any failure is a lost request
                lost += 1
                continue
            rtt.append((time.perf_counter() - t0) * 1e3)
            inf.append(float(pc.last_reply["inference_ms"]))
            lost += int(a.shape != spec.action.shape or not np.isfinite(a).all())
        load_after = os.getloadavg()[0]
        pc.close()
    finally:
        proc.terminate()
        proc.wait(30)
    r = np.asarray(rtt)
    return {
        "ddim_steps": steps, "runtime": runtime, "requests": args.requests, "lost": lost,
        "p50_ms": float(np.percentile(r, 50)), "p99_ms": float(np.percentile(r, 99)),
        "max_ms": float(r.max()), "mean_ms": float(r.mean()),
        "server_inference_p50_ms": float(np.percentile(inf, 50)),
        "load1_before": load_before, "load1_after": load_after,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--requests", type=int, default=1000, help="timed requests per setting")
    ap.add_argument("--steps", default="16,8", help="DDIM steps, comma-separated")
    ap.add_argument("--threads", type=int, default=1, help="the server's torch threads")
    ap.add_argument("--runtimes", default="onnx,trace",
                    help="the server's sampler runtimes (vitas serve --runtime), comma-separated")
    ap.add_argument("--method", default="vitas", help="observation encoder (registered method)")
    ap.add_argument("--out", default="", help="also write the results as JSON to this file")
    add_machine_args(ap)
    args = ap.parse_args()
    torch.set_num_threads(max(1, args.threads))
    machine = machine_line(yardstick=not args.no_yardstick, precision="fp32")  # bundles act in float32
    with tempfile.TemporaryDirectory() as tmp:
        bundle = make_bundle(Path(tmp), args.method)
        rows = [bench(bundle, int(s), rt, args) for s in args.steps.split(",") for rt in args.runtimes.split(",")]
    print(f"\nvitas serve round trip on 127.0.0.1, batch 1, {args.method}, 64x64 rgb + 2x16x16 tactile "
          f"+ 9-D proprio -> 8x7 chunk; server torch threads {args.threads}; {args.requests} requests\n")
    print("| DDIM steps | runtime | p50 ms | p99 ms | max ms | server inference p50 ms | lost | load1 before / after |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['ddim_steps']} | {r['runtime']} | {r['p50_ms']:.1f} | {r['p99_ms']:.1f} | {r['max_ms']:.1f} | "
              f"{r['server_inference_p50_ms']:.1f} | {r['lost']} | {r['load1_before']:.2f} / "
              f"{r['load1_after']:.2f} |")
    if args.out:
        Path(args.out).write_text(json.dumps({"machine": machine, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
