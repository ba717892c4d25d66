"""The machine line every benchmark prints first: which CPU, which precision, and yardsticks.

  python benchmarks/_machine.py                  # the machine line with the yardsticks (~5-20 s)
  python benchmarks/_machine.py --no-yardstick   # CPU, flags, torch and precision only (instant)
  python benchmarks/_machine.py --json           # the same as one JSON object

Every script in ``benchmarks/`` calls :func:`machine_line` before it measures anything and puts
the line (or the dict) into whatever table or JSON it writes, so a figure always says which
machine it came from. Fields:

* CPU: ``model name`` from /proc/cpuinfo (and lscpu's "Model name" where it differs), the CPU
  family / model / stepping numbers (on the KVM machines of this project the model name is often
  the generic "Intel(R) Xeon(R) Processor", so the numbers and flags are what tell machines apart),
  and whether the flags ``amx_bf16``, ``amx_tile``, ``avx512_bf16`` and ``avx512f`` are present.
  AMX / AVX512-BF16 mean native bfloat16; without them bfloat16 autocast is emulated and slower
  than float32.
* CPUs: ``os.cpu_count()``, the CPUs this process may run on (``sched_getaffinity``: 1 under
  ``taskset -c 0``) and the 1-minute load average (other jobs on the same cores lower every figure).
* torch version and intra-op threads, and the encoder precision: what
  ``vitas.device.pick_precision("auto", cpu)`` picks here (bfloat16 with native bfloat16, else
  float32), and the precision the benchmark itself asked for.
* Yardsticks (skipped with ``--no-yardstick``), all with the torch threads of the caller:

  - ``conv``: a conv stack 12 -> 32 -> 64 -> 128 channels (kernel 4, stride 2, padding 1, ReLU)
    on 12x64x64 inputs + Linear(128*8*8 -> 128), batch 128, forward + backward; FLOPs counted by
    ``torch.utils.flop_counter.FlopCounterMode`` (2 per multiply-add), timed over a few repeats
    after a warm-up (median), in float32 and under bfloat16 autocast: GFLOP/s. This is the shape of
    the encoders' work, so it predicts the PPO update's speed.
  - ``matmul``: a 2048 x 2048 float32 matmul, GFLOP/s (2 * 2048^3 FLOPs per call, median).
  - ``mujoco``: a lean MuJoCo scene (a box on a plane, 10 substeps of 2 ms per step, one 64x64
    offscreen frame per step, ``offsamples=0``, no shadows): steps/s of physics + render. This
    predicts the environments' speed.

Comparing figures across machines: divide a figure by the matching yardstick measured in the
same run (training and update figures by ``conv`` at the precision the run used, environment
figures by ``mujoco``) and compare the ratios; a ratio that holds on one machine should hold on
another within the run-to-run noise (~10-20% on shared cores).

Emulating the slow machine (Skylake-class Xeon: AVX-512, no AMX, no AVX512-BF16) on an AMX
machine: pin the process to one core and force float32,

  taskset -c 0 python benchmarks/bench_train.py --precision fp32 ...
  taskset -c 0 python benchmarks/_machine.py

and check the printed float32 conv yardstick: the emulation is good when it reads 45-65 GFLOP/s
(the slow machine class's range); report the machine line beside every figure measured this way.
The line shows the usable CPUs and the torch threads, so an oversubscribed core (more threads
than usable CPUs) is visible. ``--precision fp32`` matters because ``auto`` would still pick
bfloat16 on the AMX CPU.

Measured (2026-12-16, AMX machine family 6 model 167, other core idle): one AMX core with one
thread reads conv fp32 75-80 GFLOP/s and lean MuJoCo ~7300 steps/s, against 52 GFLOP/s and 1448
steps/s on the Skylake machine (2 cores). So the emulation is OUTSIDE the 45-65 range: it is
~1.5x too fast for the learner and ~5x too fast for the simulator, and figures measured this way
are upper bounds for that machine class (docs/benchmarks.md scales them by the yardsticks).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import time
from typing import Any

FLAGS = ("amx_bf16", "amx_tile", "avx512_bf16", "avx512f")
_CONV_BATCH = 128
_MATMUL_N = 2048
_SCENE_XML = """
<mujoco model="yardstick">
  <option timestep="0.002"/>
  <visual><quality offsamples="0"/></visual>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" castshadow="false"/>
    <geom type="plane" size="1 1 0.1" rgba="0.8 0.8 0.8 1"/>
    <body pos="0 0 0.3" euler="10 20 30">
      <freejoint/>
      <geom type="box" size="0.05 0.05 0.05" rgba="0.8 0.2 0.2 1"/>
    </body>
    <camera name="cam" pos="0 -0.8 0.5" xyaxes="1 0 0 0 0.5 1"/>
  </worldbody>
</mujoco>
"""


def parse_cpuinfo(text: str) -> dict[str, Any]:
    """CPU identity from the text of /proc/cpuinfo (the first processor block).

    Returns ``{"model_name": str | None, "cpu_family": int | None, "model": int | None,
    "stepping": int | None, "flags": {flag: bool for flag in FLAGS}}``. Flags are whole
    whitespace-separated tokens of the ``flags`` line ("avx512bw" does not count as
    "avx512_bf16"); a text without a flags line gives every flag False.
    """
    fields: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if fields:  # end of the first processor block
                break
            continue
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip().lower(), value.strip())

    def _int(key: str) -> int | None:
        try:
            return int(fields[key])
        except (KeyError, ValueError):
            return None

    tokens = set(fields.get("flags", "").split())
    return {
        "model_name": fields.get("model name") or None,
        "cpu_family": _int("cpu family"),
        "model": _int("model"),
        "stepping": _int("stepping"),
        "flags": {f: f in tokens for f in FLAGS},
    }


def parse_lscpu_model(text: str) -> str | None:
    """The ``Model name:`` value of ``lscpu`` output, or None."""
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() == "Model name":
            return value.strip() or None
    return None


def _read_cpuinfo() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return f.read()
    except OSError:
        return ""


def _read_lscpu() -> str:
    try:
        out = subprocess.run(
            ["lscpu"],
            check=False,
            capture_output=True,
            text=True,
            timeout=10,
            env={**os.environ, "LC_ALL": "C"},
        )
        return out.stdout if out.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        return ""


def _usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _dtype_name(dtype) -> str:
    import torch

    return str(dtype or torch.float32).replace("torch.", "")


def conv_yardstick(repeats: int = 3) -> dict[str, float]:
    """GFLOP/s of the conv stack (module docstring), forward + backward, batch 128.

    Returns ``{"conv_gflop": FLOPs of one forward + backward / 1e9, "conv_fp32_gflops": float,
    "conv_bf16_gflops": float}``; each rate is FLOPs / median seconds of ``repeats`` timed passes
    after one warm-up pass. Inputs x: [128, 12, 64, 64] float32.
    """
    import torch
    from torch import nn
    from torch.utils.flop_counter import FlopCounterMode

    if repeats < 1:
        raise ValueError(f"repeats={repeats} must be >= 1")
    g = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    net = nn.Sequential(
        nn.Conv2d(12, 32, 4, 2, 1),  # 64 -> 32
        nn.ReLU(),
        nn.Conv2d(32, 64, 4, 2, 1),  # 32 -> 16
        nn.ReLU(),
        nn.Conv2d(64, 128, 4, 2, 1),  # 16 -> 8
        nn.ReLU(),
        nn.Flatten(),
        nn.Linear(128 * 8 * 8, 128),
    )
    x = torch.rand(_CONV_BATCH, 12, 64, 64, generator=g)

    def step(dtype) -> None:
        net.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=dtype or torch.bfloat16, enabled=dtype is not None):
            y = net(x)
        y.float().pow(2).mean().backward()

    with FlopCounterMode(display=False) as fc:
        step(None)
    flops = float(fc.get_total_flops())
    out = {"conv_gflop": flops / 1e9}
    for name, dtype in (("fp32", None), ("bf16", torch.bfloat16)):
        step(dtype)  # warm-up (oneDNN picks its kernels on the first call)
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            step(dtype)
            ts.append(time.perf_counter() - t0)
        out[f"conv_{name}_gflops"] = flops / statistics.median(ts) / 1e9
    return out


def matmul_yardstick(repeats: int = 5) -> float:
    """GFLOP/s of a 2048 x 2048 float32 matmul (2 * 2048^3 FLOPs; median of ``repeats``)."""
    import torch

    if repeats < 1:
        raise ValueError(f"repeats={repeats} must be >= 1")
    g = torch.Generator().manual_seed(0)
    a = torch.rand(_MATMUL_N, _MATMUL_N, generator=g)
    b = torch.rand(_MATMUL_N, _MATMUL_N, generator=g)
    a @ b  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        ts.append(time.perf_counter() - t0)
    return 2.0 * _MATMUL_N**3 / statistics.median(ts) / 1e9


def mujoco_yardstick(steps: int = 300) -> float:
    """Steps/s of the lean scene: per step ``mj_step`` x 10 (2 ms each) + one 64x64 frame."""
    from vitas._gl import configure_offscreen_gl, create_renderer, release_renderer

    configure_offscreen_gl()  # the offscreen GL backend must be chosen before mujoco loads
    import mujoco

    if steps < 1:
        raise ValueError(f"steps={steps} must be >= 1")
    model = mujoco.MjModel.from_xml_string(_SCENE_XML)
    data = mujoco.MjData(model)
    renderer = create_renderer(model, 64, 64)
    try:
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
            renderer.scene.flags[flag] = False

        def one() -> None:
            mujoco.mj_step(model, data, nstep=10)
            renderer.update_scene(data, camera="cam")
            renderer.render()

        for _ in range(20):  # warm-up: the first frames create the GL state
            one()
        t0 = time.perf_counter()
        for i in range(steps):
            if i % 100 == 0:  # keep the box falling and tumbling, not resting
                mujoco.mj_resetData(model, data)
            one()
        return steps / (time.perf_counter() - t0)
    finally:
        release_renderer(renderer)


def yardsticks() -> dict[str, Any]:
    """All three yardsticks; a failing MuJoCo render gives ``mujoco_steps_per_s=None`` and the
    error text in ``mujoco_error`` instead of stopping the benchmark."""
    t0 = time.perf_counter()
    out: dict[str, Any] = dict(conv_yardstick())
    out["matmul_fp32_gflops"] = matmul_yardstick()
    try:
        out["mujoco_steps_per_s"], out["mujoco_error"] = mujoco_yardstick(), None
    except Exception as e:  # noqa: BLE001  (no GL / no mujoco: report, keep going)
        out["mujoco_steps_per_s"], out["mujoco_error"] = None, f"{type(e).__name__}: {e}"
    out["seconds"] = time.perf_counter() - t0
    return out


def machine_info(
    yardstick: bool = True,
    precision: str = "auto",
    cpuinfo_text: str | None = None,
    lscpu_text: str | None = None,
) -> dict[str, Any]:
    """The machine line's fields as a dict (JSON-serialisable).

    Keys: ``cpu_model`` (str), ``lscpu_model`` (str or None: lscpu's name where it differs),
    ``cpu_family`` / ``cpu_model_number`` / ``stepping`` (int or None), ``flags`` ({flag: bool}
    for :data:`FLAGS`), ``cpus`` / ``cpus_usable`` (int), ``load_avg`` (float), ``torch`` (str),
    ``torch_threads`` (int), ``precision_auto`` (str: what ``pick_precision("auto", cpu)``
    picks), ``precision_requested`` (str), ``precision`` (str: the dtype that request gives),
    ``yardstick`` (dict from :func:`yardsticks`, or None when ``yardstick=False``: nothing is
    timed). ``cpuinfo_text`` / ``lscpu_text`` replace /proc/cpuinfo and ``lscpu`` (tests).
    """
    import torch

    from vitas.device import pick_precision

    cpu = parse_cpuinfo(_read_cpuinfo() if cpuinfo_text is None else cpuinfo_text)
    ls_model = parse_lscpu_model(_read_lscpu() if lscpu_text is None else lscpu_text)
    model = cpu["model_name"] or ls_model or platform.processor() or platform.machine()
    dev = torch.device("cpu")
    return {
        "cpu_model": model,
        "lscpu_model": ls_model if ls_model and ls_model != model else None,
        "cpu_family": cpu["cpu_family"],
        "cpu_model_number": cpu["model"],
        "stepping": cpu["stepping"],
        "flags": cpu["flags"],
        "cpus": os.cpu_count() or 1,
        "cpus_usable": _usable_cpus(),
        "load_avg": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else 0.0,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "precision_auto": _dtype_name(pick_precision("auto", dev)),
        "precision_requested": precision,
        "precision": _dtype_name(pick_precision(precision, dev)),
        "yardstick": yardsticks() if yardstick else None,
    }


def format_line(info: dict[str, Any]) -> str:
    """One line of text (Markdown-safe) from :func:`machine_info`'s dict."""
    cpu = info["cpu_model"]
    if info.get("lscpu_model"):
        cpu += f" / lscpu: {info['lscpu_model']}"
    ids = ", ".join(
        f"{k} {info[f]}"
        for k, f in (
            ("family", "cpu_family"),
            ("model", "cpu_model_number"),
            ("stepping", "stepping"),
        )
        if info.get(f) is not None
    )
    flags = " ".join(f"{f}={'yes' if v else 'no'}" for f, v in info["flags"].items())
    parts = [
        f"machine: {cpu}" + (f" ({ids})" if ids else ""),
        flags,
        f"{info['cpus_usable']} of {info['cpus']} CPUs usable, load {info['load_avg']:.1f}",
        f"torch {info['torch']}, {info['torch_threads']} threads",
        (
            f"encoders: {info['precision']} (precision {info['precision_requested']}; "
            f"auto picks {info['precision_auto']} here)"
        ),
    ]
    y = info.get("yardstick")
    if y is None:
        parts.append("yardstick: skipped (--no-yardstick)")
    else:
        sim = (
            f"{y['mujoco_steps_per_s']:.0f} steps/s"
            if y.get("mujoco_steps_per_s") is not None
            else f"n/a ({y.get('mujoco_error')})"
        )
        parts.append(
            f"yardstick: conv fp32 {y['conv_fp32_gflops']:.0f} / bf16 {y['conv_bf16_gflops']:.0f} "
            f"GFLOP/s, matmul fp32 {y['matmul_fp32_gflops']:.0f} GFLOP/s, lean MuJoCo {sim}"
        )
    return " | ".join(parts)


def add_machine_args(parser: argparse.ArgumentParser) -> None:
    """Add ``--no-yardstick`` (skip the timed part of the machine line) to a benchmark's parser."""
    parser.add_argument(
        "--no-yardstick",
        action="store_true",
        help="print the machine line without the timed yardsticks (conv, matmul, lean MuJoCo)",
    )


def machine_line(
    yardstick: bool = True, precision: str = "auto", prefix: str = "# ", **kwargs: Any
) -> dict[str, Any]:
    """Print the machine line (``prefix`` + :func:`format_line`) and return the dict, with the
    printed text under ``"line"``. ``kwargs`` go to :func:`machine_info`."""
    info = machine_info(yardstick=yardstick, precision=precision, **kwargs)
    info["line"] = format_line(info)
    print(prefix + info["line"], flush=True)
    return info


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_machine_args(p)
    p.add_argument(
        "--precision", default="auto", help="encoder precision to report: auto | fp32 | bf16"
    )
    p.add_argument(
        "--json", action="store_true", help="print the fields as one JSON object instead"
    )
    args = p.parse_args(argv)
    if args.json:
        info = machine_info(yardstick=not args.no_yardstick, precision=args.precision)
        info["line"] = format_line(info)
        print(json.dumps(info))
    else:
        machine_line(yardstick=not args.no_yardstick, precision=args.precision, prefix="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
