"""One sweep trial, on whatever machine runs it: a run folder's state, its lock, the trainer.

``run_trial(job)`` is what a Ray worker runs for one run of ``vitas sweep``
(``vitas.experiments.sweep``): it takes the run's lock (``ROOT/_sweep/locks/<run>.lock``; a run
locked by another process is reported ``busy``), looks at the run folder again (``classify``:
a valid eval.json -> skip, a checkpoint -> ``vitas train --resume``, else clear it and start),
runs ``vitas train`` in a subprocess with its output appended to ``ROOT/_sweep/logs/<run>.log``,
and on failure writes ``sweep_error.txt`` (command, exit code, log tail) into the run folder.

The subprocess holds the run's lock too (an inherited file descriptor) and, on Linux, gets
SIGTERM when its parent dies (``PR_SET_PDEATHSIG``), so a killed sweep leaves no trainer behind
and never two trainers on one folder. Plain Python: tests call it without Ray.
"""

from __future__ import annotations

import fcntl
import json
import os
import shlex
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vitas.checkpoint import atomic_write_text, list_checkpoints

HOUSE = "_sweep"  # the sweep's own files under a root: ray/, logs/, locks/, sweep.lock
ERROR_FILE = "sweep_error.txt"
# exit codes of a trainer stopped from outside: SIGINT / SIGKILL / SIGTERM, vitas's 130, 128+15
INTERRUPTED_CODES = (-2, -9, -15, 130, 143)
# TrainConfig fields that do not belong to the recorded grid: per run, or runtime only
NOT_FIXED = {
    "task", "method", "seed", "run_dir", "runs_root", "method_options", "env_options",
    "progress", "print_config", "torch_threads", "device", "max_train_minutes",
    "checkpoint_every", "keep_checkpoints",
}
# what a run folder may hold that a fresh start clears (it has no checkpoint, so no progress)
_RUN_FILES = {"config.json", "provenance.json", "metrics.jsonl", "tb", "checkpoints", "curve.png",
              "eval.json", ERROR_FILE}
# the trainer subprocess: dies with its parent (the Ray worker; Linux), then runs `vitas ...`
_CHILD = (
    "import os, signal, sys\n"
    "try:\n"
    "    import ctypes; ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG\n"
    "except Exception:\n"
    "    pass\n"
    "if os.getppid() != int(sys.argv[1]):\n"
    "    sys.exit(143)\n"
    "sys.argv = sys.argv[2:]\n"
    "import runpy; runpy.run_module('vitas.cli', run_name='__main__')\n"
)


def fmt_value(v: Any) -> str:
    """A grid value in a folder name: ``0.1``, ``1e-05``, ``true``, ``paper``."""
    s = json.dumps(v) if not isinstance(v, str) else v
    return "".join(c if c.isalnum() or c in "._+-" else "_" for c in s)


@dataclass(frozen=True)
class RunSpec:
    """One run of the grid; its folder is ``root / rel``."""

    task: str
    method: str
    seed: int
    point: tuple[tuple[str, Any], ...] = ()  # grid point, keys sorted

    @property
    def label(self) -> str:
        return self.method + "".join(f"-{k}={fmt_value(v)}" for k, v in self.point)

    @property
    def rel(self) -> str:
        return f"{self.task}/{self.label}/seed{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        return {"task": self.task, "method": self.method, "seed": self.seed,
                "point": [list(kv) for kv in self.point], "rel": self.rel}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunSpec:
        return cls(d["task"], d["method"], int(d["seed"]), tuple(tuple(kv) for kv in d["point"]))


@dataclass(frozen=True)
class RunState:
    kind: str  # "finished" | "resume" | "start" | "running"
    step: int | None = None
    note: str = ""


def read_eval(run_dir: Path) -> dict[str, Any] | None:
    """eval.json when it holds a success rate in [0, 1], else None."""
    try:
        ev = json.loads((run_dir / "eval.json").read_text("utf-8"))
        ok = isinstance(ev, dict) and isinstance(ev.get("success_rate"), (int, float))
        return ev if ok and 0.0 <= ev["success_rate"] <= 1.0 else None
    except (OSError, ValueError):
        return None


def checkpoint_steps(run_dir: Path) -> list[int]:
    """Steps of the checkpoints with both files (record and tensors)."""
    out = []
    for base in list_checkpoints(run_dir / "checkpoints"):
        if base.with_suffix(".safetensors").is_file():
            out.append(int(base.name.split("_")[1]))
    return out


def classify(run_dir: Path) -> RunState:
    """What a sweep does with ``run_dir``: skip (finished), resume, or start."""
    ev = read_eval(run_dir)
    if ev is not None:
        return RunState("finished", ev.get("step"), f"success {ev['success_rate']:.2f}")
    steps = checkpoint_steps(run_dir)
    failed = "; failed before" if (run_dir / ERROR_FILE).is_file() else ""
    if (run_dir / "config.json").is_file() and steps:
        return RunState("resume", max(steps), f"from step {max(steps)}{failed}")
    return RunState("start", None, failed[2:])


def house_path(root: Path, kind: str, spec: RunSpec, suffix: str) -> Path:
    """``root/_sweep/<kind>/<task>/<label>/seed<S><suffix>`` (kind: logs, locks)."""
    return root / HOUSE / kind / (spec.rel + suffix)


def try_lock(path: Path) -> Any:
    """An exclusive lock on ``path`` (an open file; close to release), or None when another
    process holds it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    f = open(path, "a")  # noqa: SIM115 - the open file is the lock
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        return None
    return f


def is_locked(path: Path) -> bool:
    """Whether another process holds the lock on ``path`` (creates nothing)."""
    if not path.is_file():
        return False
    with open(path) as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return True
        fcntl.flock(f, fcntl.LOCK_UN)
    return False


def clear_stale(run_dir: Path) -> None:
    """Empty a run folder that holds no checkpoint (a run killed before its first one, or
    a failure record), so ``vitas train`` can create it; unknown files stop it (ValueError)."""
    if not run_dir.exists():
        return
    unknown = [p.name for p in run_dir.iterdir()
               if p.name not in _RUN_FILES and not p.name.startswith(".")]
    if unknown or checkpoint_steps(run_dir):
        raise ValueError(f"{run_dir} holds files a sweep does not own ({unknown}); move them away")
    shutil.rmtree(run_dir)


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


# ---------------------------------------------------------------------------------------------
# one trial (runs in a Ray worker; plain Python, testable without Ray)
# ---------------------------------------------------------------------------------------------
def _tail(path: Path, start: int, lines: int = 80) -> str:
    with open(path, "rb") as f:
        f.seek(start)
        text = f.read().decode("utf-8", "replace")
    return "\n".join(text.splitlines()[-lines:])


def run_trial(job: dict[str, Any], launcher: Sequence[str] | None = None) -> dict[str, Any]:
    """Skip, resume or start one run (decided here, under the run's lock) and train it in a
    subprocess; returns {status, rel, action, ...}; never raises for a failing run."""
    root, spec = Path(job["root"]), RunSpec.from_dict(job["run"])
    run_dir, t0 = root / spec.rel, time.time()
    out: dict[str, Any] = {"rel": spec.rel, "host": socket.gethostname()}
    lock = try_lock(house_path(root, "locks", spec, ".lock"))
    if lock is None:
        return {**out, "status": "busy", "action": "none", "error": "locked by another process"}
    try:
        state = classify(run_dir)
        if state.kind == "finished":
            return {**out, "status": "skipped", "action": "skip", "step": state.step,
                    "success_rate": read_eval(run_dir)["success_rate"]}
        if state.kind == "resume":
            argv = job["resume_argv"]
            (run_dir / ERROR_FILE).unlink(missing_ok=True)
        else:
            clear_stale(run_dir)
            argv = job["train_argv"]
        out["action"] = state.kind
        log = house_path(root, "logs", spec, ".log")
        log.parent.mkdir(parents=True, exist_ok=True)
        cmd = [*(launcher or [sys.executable, "-c", _CHILD, str(os.getpid()), "vitas"]), *argv]
        threads = str(job["threads"])
        env = {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads,
               "PYTHONUNBUFFERED": "1"}
        with open(log, "ab") as f:
            start = f.tell()
            f.write(f"=== {utc_now()} {state.kind} on {out['host']}: vitas {shlex.join(argv)}\n"
                    .encode())
            f.flush()
            proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env,
                                    stdin=subprocess.DEVNULL, pass_fds=(lock.fileno(),))
            try:
                rc = proc.wait()
            finally:
                if proc.poll() is None:
                    proc.terminate()
                    proc.wait(60)
        out["wall_s"] = round(time.time() - t0, 1)
        ev = read_eval(run_dir)
        if rc == 0 and ev is not None:
            return {**out, "status": "finished", "step": ev.get("step"),
                    "success_rate": ev["success_rate"]}
        if rc in INTERRUPTED_CODES:  # stopped from outside (Ctrl-C, kill): resumable, no error
            return {**out, "status": "interrupted", "error": f"stopped (exit code {rc})"}
        tail = _tail(log, start)
        last = next((ln for ln in reversed(tail.splitlines()) if ln.strip()), "")
        why = f"exit code {rc}" + (" (no eval.json)" if rc == 0 else "")
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run_dir / ERROR_FILE, (
            f"vitas sweep: this run failed ({why}) at {utc_now()} on {out['host']}\n"
            f"command: vitas {shlex.join(argv)}\nfull log: {log}\n\n--- log tail ---\n{tail}\n"))
        return {**out, "status": "failed", "error": f"{why}: {last}"[:500]}
    except Exception as e:  # noqa: BLE001 - a bug or a full disk: recorded like a failing run
        return {**out, "status": "failed", "action": out.get("action", "none"),
                "error": f"{type(e).__name__}: {e}"[:500]}
    finally:
        lock.close()


def tune_trial(config: dict[str, Any]) -> dict[str, Any]:
    """The Ray Tune trainable: one run; its return value is the trial's result."""
    return run_trial(config["job"])
