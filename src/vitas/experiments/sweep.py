"""``vitas sweep``: one PPO run per (task, method, seed, grid point), on Ray Tune.

  vitas sweep --tasks insertion-easy --methods vitas cnn --seeds 1 2 3 --total-steps 100000 \\
      --root runs/cmp
  vitas sweep ... --grid lam=0.1,0.5,1,5,10,100          # a method-option axis (repeatable)
  vitas sweep ... --dry-run                              # the grid and what would run
  vitas sweep ... --address auto                         # join a running Ray cluster
  vitas sweep ... -- --num-envs 4 --checkpoint-every 10000   # more `vitas train` flags

Every run is a normal ``vitas train`` run folder, ``ROOT/<task>/<method>[-key=value...]/seed<S>``
(grid keys sorted), trained in a subprocess (``python -m vitas.cli train``: a crash or a torch
thread setting stays in it) with ``--max-train-minutes None`` (step-budgeted: machine load cannot
change results) and ``--torch-threads`` = ``--cpus-per-trial``.

Idempotent and resumable; the run folders are the source of truth: a folder with a valid
eval.json is finished (skipped), one with a checkpoint is resumed (``vitas train --resume``: a
kill loses at most one ``checkpoint_every`` interval), any other is (cleared and) started. Each
trial decides this again when it starts, under a lock (``ROOT/_sweep/locks``), so two sweeps on
one root never train the same run; the trainer subprocess holds the lock too and dies with its
Ray worker. A failing run leaves ``sweep_error.txt`` (command, exit code, log tail) in its folder
and the others go on; its full log is ``ROOT/_sweep/logs/<run>.log``.

``ROOT/sweep.json`` records the grid. Tasks, methods, seeds and grid values may be added on a
later call; the fixed settings (preset, total steps, method / env options, grid keys, every
resolved ``vitas train`` setting) must match the record ("root holds a different grid").
Ray Tune's own files go to ``ROOT/_sweep/ray`` (disposable).

Exit codes: 0 every run finished, 1 some run failed, 2 bad input (nothing started), 130
interrupted (rerun the same command to go on).
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import os
import shlex
import socket
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from vitas.checkpoint import atomic_write_text
from vitas.config import EXIT_INTERRUPTED, format_value, parse_kv, parse_value, run_command
from vitas.envs.registry import legacy_options, recorded_options, task_info
from vitas.envs.vector import make_vector_env, task_env_fns
from vitas.experiments.trial import (
    ERROR_FILE,
    HOUSE,
    NOT_FIXED,
    RunSpec,
    RunState,
    classify,
    house_path,
    is_locked,
    try_lock,
    tune_trial,
    utc_now,
)
from vitas.methods.registry import method_info
from vitas.rl.agent import build_agent, env_spec
from vitas.rl.config import PRESET_NAMES, parse_config

SWEEP_FILE = "sweep.json"
EXIT_SOME_FAILED = 1
# flags a sweep sets itself for every run; passing them after `--` is an error
OWN_FLAGS = (
    "--task", "--method", "--seed", "--total-steps", "--run-dir", "--runs-root", "--preset",
    "--method-options", "--env-options", "--max-train-minutes", "--resume", "--print-config",
    "--torch-threads", "--progress", "--no-progress",
)


# ---------------------------------------------------------------------------------------------
# the grid
# ---------------------------------------------------------------------------------------------
def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``["lam=0.1,0.5", "mu=0.01"]`` -> ``{"lam": [0.1, 0.5], "mu": [0.01]}``."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--grid {item!r} is not of the form KEY=V1,V2,...")
        key, _, vals = item.partition("=")
        key = key.strip()
        if not key.isidentifier():
            raise ValueError(f"--grid: {key!r} is not a valid option name")
        if key in grid:
            raise ValueError(f"--grid {key} is given twice; list all its values in one --grid")
        values = [parse_value(v.strip()) for v in vals.split(",") if v.strip()]
        if not values:
            raise ValueError(f"--grid {key}= has no values")
        grid[key] = list(dict.fromkeys(values))
    return grid


@dataclass
class Sweep:
    """The grid of one ``vitas sweep`` call (``root`` absolute)."""

    root: Path
    tasks: list[str]
    methods: list[str]
    seeds: list[int]
    total_steps: int
    preset: str = "cpu"
    method_options: dict[str, Any] = field(default_factory=dict)
    env_options: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    train_args: list[str] = field(default_factory=list)

    def points(self) -> list[tuple[tuple[str, Any], ...]]:
        keys = sorted(self.grid)
        return [tuple(zip(keys, vals)) for vals in itertools.product(*(self.grid[k] for k in keys))]

    def runs(self) -> list[RunSpec]:
        """Every run, seed-major (a partial sweep has seed 1 of everything first)."""
        return [RunSpec(t, m, s, p) for s in self.seeds for t in self.tasks for m in self.methods
                for p in self.points()]

    def base_argv(self, spec: RunSpec) -> list[str]:
        """The ``vitas train`` flags of ``spec`` without the run folder and thread count."""
        mo = {**self.method_options, **dict(spec.point)}
        argv = ["--task", spec.task, "--method", spec.method, "--seed", str(spec.seed),
                "--total-steps", str(self.total_steps), "--preset", self.preset,
                "--max-train-minutes", "None", "--no-progress", *self.train_args]
        if mo:
            argv += ["--method-options", *(f"{k}={format_value(v)}" for k, v in mo.items())]
        if self.env_options:
            argv += ["--env-options", *(f"{k}={format_value(v)}" for k, v in self.env_options.items())]
        return argv

    def train_argv(self, spec: RunSpec, threads: int) -> list[str]:
        return ["train", *self.base_argv(spec), "--run-dir", str(self.root / spec.rel),
                "--torch-threads", str(threads)]

    def resume_argv(self, spec: RunSpec) -> list[str]:
        return ["train", "--resume", str(self.root / spec.rel), "--total-steps",
                str(self.total_steps), "--eval-episodes", str(self.fixed()["train"]["eval_episodes"]),
                "--no-progress"]

    def fixed(self) -> dict[str, Any]:
        """The settings every run of the root shares (compared with sweep.json's record)."""
        if not hasattr(self, "_fixed"):
            cfg = parse_config(["--preset", self.preset, "--total-steps", str(self.total_steps),
                                "--max-train-minutes", "None", *self.train_args]).to_dict()
            self._fixed = {
                "preset": self.preset, "total_steps": self.total_steps,
                "method_options": self.method_options, "env_options": self.env_options,
                "grid_keys": sorted(self.grid), "train_args": list(self.train_args),
                "train": {k: v for k, v in cfg.items() if k not in NOT_FIXED},
            }
        return self._fixed


def check_sweep(sweep: Sweep) -> None:
    """The cheap checks before anything starts (ValueError naming the bad input): names in the
    registries, flags, values (``check_builds`` then builds what the runs will build)."""
    for name, vals in (("tasks", sweep.tasks), ("methods", sweep.methods), ("seeds", sweep.seeds)):
        if not vals:
            raise ValueError(f"--{name} needs at least one value")
    for t in sweep.tasks:
        task_info(t)
    for m in sweep.methods:
        method_info(m)
    if sweep.preset not in PRESET_NAMES:
        raise ValueError(f"preset={sweep.preset!r} is invalid; allowed: {' | '.join(PRESET_NAMES)}")
    if sweep.total_steps < 1:
        raise ValueError(f"total_steps={sweep.total_steps} is invalid; allowed: an integer >= 1")
    both = sorted(set(sweep.grid) & set(sweep.method_options))
    if both:
        raise ValueError(f"{both} are both --grid axes and --method-options; give each once")
    for a in sweep.train_args:
        if a.split("=", 1)[0].replace("_", "-") in OWN_FLAGS:
            raise ValueError(f"`{a}` after `--`: vitas sweep sets {a.split('=', 1)[0]} itself; "
                             "use the sweep's own flag")
    if sweep.fixed()["train"]["eval_episodes"] < 1:
        raise ValueError("--eval-episodes 0: a sweep run is finished when eval.json exists; "
                         "allowed: an integer >= 1")


def check_builds(sweep: Sweep) -> dict[str, dict[str, dict[str, Any]]]:
    """Build each (task, method, grid point) once as ``vitas train`` would (one environment per
    task, the method on its observations): a bad option is a ValueError naming the run.
    Returns every method's options as built ({task: {label: config_dict, JSON form}}), which
    sweep.json records (``check_method_configs``)."""
    configs: dict[str, dict[str, dict[str, Any]]] = {}
    specs: dict[tuple[str, int, str], Any] = {}
    for spec in [RunSpec(t, m, sweep.seeds[0], p) for t in sweep.tasks for m in sweep.methods
                 for p in sweep.points()]:
        cfg = parse_config(sweep.base_argv(spec))
        key = (cfg.task, cfg.frame_stack, json.dumps(cfg.env_kwargs, sort_keys=True))
        try:
            if key not in specs:
                envs = make_vector_env(task_env_fns(cfg.task, 1, cfg.seed, cfg.frame_stack,
                                                    cfg.env_kwargs), "sync")
                try:
                    specs[key] = env_spec(envs)
                finally:
                    envs.close()
            method, _ = build_agent(cfg.method, cfg.method_kwargs, *specs[key], cfg, torch.device("cpu"))
        except ValueError as e:
            raise ValueError(f"{spec.task}/{spec.label}: {e}") from e
        configs.setdefault(spec.task, {})[spec.label] = json.loads(json.dumps(method.config_dict()))
    return configs


def check_method_configs(sweep: Sweep, configs: dict[str, dict[str, dict[str, Any]]]) -> None:
    """ValueError when a method recorded in the root's sweep.json would build with other
    options now (a constructor default or a preset option changed since): resumed runs would
    keep the recorded value (``pinned_method_options``) while new runs took the new one, and the
    grid would mix the two. Records from before 2026-12-21 hold no method configs."""
    rec = load_record(sweep.root) or {}
    old = rec.get("method_configs") or {}
    diff = []
    for task, labels in configs.items():
        for label, now in labels.items():
            for k, a in sorted((old.get(task, {}).get(label) or {}).items()):
                if now.get(k, "<unset>") != a:
                    diff.append(f"{task}/{label}.{k}: recorded {a!r}, now {now.get(k, '<unset>')!r}")
    if diff:
        raise ValueError(
            f"root {sweep.root}: a method default changed since its runs were recorded "
            f"({'; '.join(diff)}); its unfinished runs would resume with the recorded values and "
            "new runs start with the new ones. Use another --root, or restore the default")


def _diff(old: dict[str, Any], new: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<unset>"), new.get(k, "<unset>")
        if isinstance(a, dict) and isinstance(b, dict) and k == "train":
            out += _diff(a, b, "")
        elif a != b and k != "train_args":
            out.append(f"{prefix}{k}: recorded {a!r}, now {b!r}")
    return out


def _union(a: list[Any], b: list[Any]) -> list[Any]:
    return list(dict.fromkeys([*a, *b]))


def load_record(root: Path) -> dict[str, Any] | None:
    path = root / SWEEP_FILE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text("utf-8"))
    except ValueError as e:
        raise ValueError(f"{path} is corrupt ({e}); delete it to start the record again") from e


def task_options(sweep: Sweep) -> dict[str, dict[str, Any]]:
    """Every task's options as its runs get them, defaults included ({task: options})."""
    return {t: recorded_options(t, **sweep.env_options) for t in sweep.tasks}


def check_record(sweep: Sweep) -> dict[str, Any] | None:
    """The root's record; ValueError when its fixed settings differ from this sweep's, or when
    a task's resolved options do (a task default changed since: pin it with --env-options)."""
    rec = load_record(sweep.root)
    if rec is not None:
        old = rec.get("task_options") or {}  # absent in records written before 2026-12-21
        fixed_old, fixed_new = dict(rec.get("fixed", {})), dict(sweep.fixed())
        if old:  # the options the runs get are compared below, however they are spelled
            fixed_old.pop("env_options", None)
            fixed_new.pop("env_options", None)
        diff = list(dict.fromkeys(_diff(fixed_old, fixed_new)))
        for task, opts in task_options(sweep).items():
            # an option added to the task since: what ran is the value the task declares for
            # such records (register_task(added=...)), else its default (not compared)
            rec_opts = legacy_options(task, old[task]) if old.get(task) else {}
            for k, a in sorted(rec_opts.items()):
                if k not in opts:
                    diff.append(f"task option {task}.{k}={a!r} is recorded and no longer exists")
                elif opts[k] != a:
                    diff.append(f"task option {task}.{k}: recorded {a!r}, now {opts[k]!r} "
                                f"(pass --env-options {k}={format_value(a)} to keep the grid)")
        if diff:
            raise ValueError(
                f"root {sweep.root} holds a different grid ({'; '.join(diff)}); use another "
                "--root, or pass the recorded settings (vitas train flags go after `--`)")
    return rec


def write_record(sweep: Sweep, argv: Sequence[str],
                 method_configs: dict[str, dict[str, dict[str, Any]]] | None = None) -> None:
    """Merge this sweep into ROOT/sweep.json (under a lock; ValueError on a different grid);
    ``method_configs`` (``check_builds``) joins the record's."""
    lock = try_lock(sweep.root / HOUSE / "sweep.lock")
    for _ in range(100):
        if lock is not None:
            break
        time.sleep(0.1)
        lock = try_lock(sweep.root / HOUSE / "sweep.lock")
    try:
        rec = check_record(sweep) or {"format": 1, "tasks": [], "methods": [], "seeds": [],
                                      "grid": {}, "runs": [], "invocations": []}
        rec["fixed"] = sweep.fixed()
        rec["task_options"] = {**(rec.get("task_options") or {}), **task_options(sweep)}
        if method_configs:
            mc = rec.get("method_configs") or {}
            rec["method_configs"] = {t: {**mc.get(t, {}), **method_configs.get(t, {})}
                                     for t in _union(list(mc), list(method_configs))}
        rec["tasks"] = _union(rec["tasks"], sweep.tasks)
        rec["methods"] = _union(rec["methods"], sweep.methods)
        rec["seeds"] = _union(rec["seeds"], sweep.seeds)
        rec["grid"] = {k: _union(rec["grid"].get(k, []), v) for k, v in sweep.grid.items()}
        rec["runs"] = _union(rec["runs"], [s.rel for s in sweep.runs()])
        rec["invocations"].append({"utc": utc_now(), "host": socket.gethostname(),
                                   "command": shlex.join(["vitas", "sweep", *argv])})
        atomic_write_text(sweep.root / SWEEP_FILE, json.dumps(rec, indent=2))
    finally:
        if lock is not None:
            lock.close()


def make_job(sweep: Sweep, spec: RunSpec, threads: int) -> dict[str, Any]:
    """Everything a trial needs, as JSON-ready data."""
    return {"root": str(sweep.root), "run": spec.to_dict(), "threads": threads,
            "train_argv": sweep.train_argv(spec, threads), "resume_argv": sweep.resume_argv(spec)}


# ---------------------------------------------------------------------------------------------
# the driver
# ---------------------------------------------------------------------------------------------
def plan(sweep: Sweep) -> list[tuple[RunSpec, RunState]]:
    """Every run with what this call would do with it (as seen from this machine)."""
    out = []
    for spec in sweep.runs():
        st = classify(sweep.root / spec.rel)
        if st.kind != "finished" and is_locked(house_path(sweep.root, "locks", spec, ".lock")):
            st = RunState("running", st.step, "locked by another sweep")
        out.append((spec, st))
    return out


def describe(sweep: Sweep, runs: list[tuple[RunSpec, RunState]]) -> list[str]:
    f = sweep.fixed()
    n_pts = len(sweep.points())
    flags = f", vitas train flags {' '.join(sweep.train_args)}" if sweep.train_args else ""
    lines = [
        (f"sweep {sweep.root}: {len(sweep.tasks)} task(s) x {len(sweep.methods)} method(s) x "
         f"{n_pts} grid point(s) x {len(sweep.seeds)} seed(s) = {len(runs)} runs"),
        (f"  preset {sweep.preset}, {sweep.total_steps} steps per run, method options "
         f"{sweep.method_options or '{}'}, env options {sweep.env_options or '{}'}{flags}"),
        f"  eval episodes {f['train']['eval_episodes']}, no time cap",
    ]
    lines += [f"  grid {k} = {', '.join(map(str, v))}" for k, v in sweep.grid.items()]
    verbs = {"finished": "skip", "resume": "resume", "start": "start", "running": "busy"}
    for spec, st in runs:
        lines.append(f"  {verbs[st.kind]:<7} {spec.rel}" + (f"  ({st.note})" if st.note else ""))
    c = Counter(st.kind for _, st in runs)
    lines.append(f"{c['finished']} finished (skip), {c['resume']} to resume, {c['start']} to "
                 f"start" + (f", {c['running']} running elsewhere" if c["running"] else ""))
    return lines


def _progress_callback(total: int, say: Callable[[str], None]) -> Any:
    from ray import tune

    class Progress(tune.Callback):
        def __init__(self) -> None:
            self.done = 0

        def on_trial_start(self, iteration, trials, trial, **info):
            say(f"[sweep] start   {trial.config['job']['run']['rel']} "
                f"({trial.config['job'].get('plan', '')})")

        def on_trial_complete(self, iteration, trials, trial, **info):
            self.done += 1
            r = trial.last_result or {}
            extra = (f"success {r['success_rate']:.2f} at step {r.get('step')}"
                     if r.get("success_rate") is not None else r.get("error", ""))
            wall = f", {r['wall_s']:.0f} s" if "wall_s" in r else ""
            say(f"[sweep {self.done}/{total}] {r.get('status', '?'):<8} "
                f"{trial.config['job']['run']['rel']}: {extra}{wall}")

        def on_trial_error(self, iteration, trials, trial, **info):
            self.done += 1
            say(f"[sweep {self.done}/{total}] failed   {trial.config['job']['run']['rel']}: "
                "the trial's worker died (see the Ray logs)")

    return Progress()


def _machine_cpus() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _init_ray(address: str | None, num_cpus: int | None, cpus: int, gpus: float) -> None:
    for k, v in (("RAY_AIR_NEW_OUTPUT", "0"), ("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1"),
                 ("RAY_USAGE_STATS_ENABLED", "0"), ("RAY_DEDUP_LOGS", "0")):
        os.environ.setdefault(k, v)
    import ray

    quiet = {"logging_level": logging.ERROR, "log_to_driver": False}
    if address is None:
        n = num_cpus or _machine_cpus()
        if cpus > n:
            raise ValueError(f"--cpus-per-trial {cpus} > the {n} CPUs of the local Ray instance")
        ray.init(num_cpus=n, include_dashboard=False, object_store_memory=256 * 2**20, **quiet)
    else:
        try:
            ray.init(address=address, **quiet)
        except (ConnectionError, RuntimeError) as e:
            raise ValueError(f"cannot join the Ray cluster at --address {address}: {e}") from e
    fits = [nd for nd in ray.nodes() if nd.get("Alive")
            and nd["Resources"].get("CPU", 0) >= cpus and nd["Resources"].get("GPU", 0) >= gpus]
    if not fits:
        ray.shutdown()
        raise ValueError(f"no Ray node has {cpus} CPUs and {gpus} GPUs for one trial "
                         "(--cpus-per-trial / --gpus-per-trial)")


def run_sweep(
    sweep: Sweep,
    argv: Sequence[str] = (),
    address: str | None = None,
    cpus: int = 2,
    gpus: float = 0.0,
    num_cpus: int | None = None,
    max_concurrent: int | None = None,
    say: Callable[[str], None] = print,
    method_configs: dict[str, dict[str, dict[str, Any]]] | None = None,
) -> int:
    """Record the grid, run what is not finished on Ray Tune, print the summary; exit code."""
    runs = plan(sweep)
    for line in describe(sweep, runs):
        say(line)
    write_record(sweep, argv, method_configs)
    todo = [(spec, st) for spec, st in runs if st.kind != "finished"]
    results: dict[str, dict[str, Any]] = {
        spec.rel: {"status": "skipped", "rel": spec.rel} for spec, st in runs
        if st.kind == "finished"}
    interrupted = False
    if todo:
        jobs = [{**make_job(sweep, spec, cpus), "plan": st.note or st.kind} for spec, st in todo]
        _init_ray(address, num_cpus, cpus, gpus)
        import ray
        from ray import tune

        try:
            tuner = tune.Tuner(
                tune.with_resources(tune_trial, {"cpu": cpus, "gpu": gpus}),
                param_space={"job": tune.grid_search(jobs)},
                tune_config=tune.TuneConfig(
                    num_samples=1, max_concurrent_trials=max_concurrent,
                    trial_name_creator=lambda t: t.config["job"]["run"]["rel"].replace("/", "__"),
                    trial_dirname_creator=lambda t: f"trial_{t.trial_id}"),
                run_config=tune.RunConfig(
                    name=f"sweep-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}",
                    storage_path=str(sweep.root / HOUSE / "ray"), verbose=0,
                    callbacks=[_progress_callback(len(jobs), say)],
                    failure_config=tune.FailureConfig(max_failures=0)),
            )
            grid = tuner.fit()
            for r in grid:
                if not r.config:  # a trial Tune never started or lost on Ctrl-C: the folders tell
                    interrupted = True
                    continue
                rel = r.config["job"]["run"]["rel"]
                if r.error is not None:
                    results[rel] = {"status": "failed", "rel": rel, "error": str(r.error)[:500]}
                elif r.metrics and "status" in r.metrics:
                    results[rel] = dict(r.metrics)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            ray.shutdown()
    return _summary(sweep, runs, results, interrupted, say)


def _summary(sweep: Sweep, runs: list[tuple[RunSpec, RunState]],
             results: dict[str, dict[str, Any]], interrupted: bool,
             say: Callable[[str], None]) -> int:
    status = Counter()
    for spec, _ in runs:
        r = results.get(spec.rel)
        status[r["status"] if r else "not run"] += 1
        if r and r["status"] == "failed":
            say(f"  FAILED {spec.rel}: {r.get('error', '')}\n"
                f"         see {sweep.root / spec.rel / ERROR_FILE}")
    stopped = status["not run"] + status["interrupted"]
    say(f"sweep {sweep.root}: {status['finished']} finished, {status['failed']} failed, "
        f"{status['skipped']} skipped (finished before), {status['busy']} busy (another sweep), "
        f"{stopped} interrupted or not run")
    if interrupted or stopped:
        say("interrupted: rerun the same command to go on (finished runs are skipped, "
            "interrupted ones resume from their last checkpoint)")
        return EXIT_INTERRUPTED
    return EXIT_SOME_FAILED if status["failed"] else 0


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="vitas sweep",
        description="One PPO run (a `vitas train` run folder) per task x method x seed x grid "
        "point, on Ray Tune; rerun the same command to resume. Flags after `--` go to every "
        "`vitas train`. docs/experiments.md has the guide.")
    p.add_argument("--tasks", nargs="+", required=True, metavar="T", help="task names (vitas envs)")
    p.add_argument("--methods", nargs="+", required=True, metavar="M",
                   help="method names (vitas methods)")
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3], metavar="S",
                   help="seeds (default: 1 2 3)")
    p.add_argument("--total-steps", type=int, required=True, help="environment steps per run")
    p.add_argument("--root", required=True, help="folder of the run folders (shared storage on a "
                   "cluster)")
    p.add_argument("--preset", default="cpu", choices=PRESET_NAMES, help="vitas train preset")
    p.add_argument("--method-options", nargs="*", default=[], metavar="K=V",
                   help="method options of every run")
    p.add_argument("--env-options", nargs="*", default=[], metavar="K=V",
                   help="task options of every run")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a method-option axis (repeatable; the grid is their product)")
    p.add_argument("--address", default=None, help="join this Ray cluster (auto or HOST:PORT); "
                   "default: start a local Ray instance sized to this machine")
    p.add_argument("--cpus-per-trial", type=int, default=2,
                   help="CPUs Ray reserves per run, also its --torch-threads (default 2)")
    p.add_argument("--gpus-per-trial", type=float, default=0.0,
                   help="GPUs Ray reserves per run (default 0)")
    p.add_argument("--num-cpus", type=int, default=None,
                   help="CPUs of the local Ray instance (default: all of this machine's)")
    p.add_argument("--max-concurrent", type=int, default=None,
                   help="at most this many runs at once (default: as many as fit)")
    p.add_argument("--dry-run", action="store_true",
                   help="print the grid and what would be skipped / resumed / started; start "
                   "nothing, write nothing")
    return p


def parse_sweep(argv: Sequence[str]) -> tuple[Sweep, argparse.Namespace]:
    argv = list(argv)
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1 :]
    a = build_parser().parse_args(argv)
    for name in ("cpus_per_trial", "max_concurrent", "num_cpus"):
        v = getattr(a, name)
        if v is not None and v < 1:
            raise ValueError(f"--{name.replace('_', '-')} {v} is invalid; allowed: an integer >= 1")
    if a.gpus_per_trial < 0:
        raise ValueError(f"--gpus-per-trial {a.gpus_per_trial} is invalid; allowed: >= 0")
    sweep = Sweep(
        root=Path(a.root).expanduser().resolve(), tasks=list(dict.fromkeys(a.tasks)),
        methods=list(dict.fromkeys(a.methods)), seeds=list(dict.fromkeys(a.seeds)),
        total_steps=a.total_steps, preset=a.preset,
        method_options=parse_kv(a.method_options, "--method-options"),
        env_options=parse_kv(a.env_options, "--env-options"), grid=parse_grid(a.grid),
        train_args=extra)
    return sweep, a


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        sweep, a = parse_sweep(argv)
        check_sweep(sweep)
        check_record(sweep)
        configs = check_builds(sweep)
        check_method_configs(sweep, configs)
        if a.dry_run:
            for line in describe(sweep, plan(sweep)):
                print(line)
            print("dry run: nothing started, nothing written")
            return 0
        return run_sweep(sweep, argv, a.address, a.cpus_per_trial, a.gpus_per_trial,
                         a.num_cpus, a.max_concurrent,
                         say=lambda s: print(s, flush=True), method_configs=configs)

    return run_command("vitas sweep", body,
                       resume_hint="rerun the same command: finished runs are skipped, "
                       "interrupted ones resume")


if __name__ == "__main__":
    raise SystemExit(main())
