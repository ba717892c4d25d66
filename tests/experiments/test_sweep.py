"""`vitas sweep`: the grid, its run folders' names and commands, bad input (unknown method /
task, a root holding a different grid), `--dry-run`, run-folder states, locks and failure
records (fast, no Ray); and, marked slow, a real 2-run sweep on a local Ray instance: rerun
skips both, a run killed mid-way is resumed from its checkpoint, not restarted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import vitas.experiments.sweep as sweep_module
from vitas.experiments.sweep import (
    check_builds,
    check_record,
    main,
    parse_grid,
    parse_sweep,
    write_record,
)
from vitas.experiments.trial import (
    ERROR_FILE,
    RunSpec,
    RunState,
    classify,
    house_path,
    run_trial,
    try_lock,
)

TINY = ["--", "--num-envs", "2", "--num-steps", "64", "--minibatch-size", "64",
        "--update-epochs", "1", "--checkpoint-every", "256", "--eval-episodes", "2"]


def sweep_args(root: Path, *more: str, methods=("cnn", "vitas"), seeds=("1",),
               steps="2048") -> list[str]:
    return ["--tasks", "insertion-easy", "--methods", *methods, "--seeds", *seeds,
            "--total-steps", steps, "--root", str(root), *more]


def dry(args: list[str]) -> list[str]:
    """``args`` with --dry-run before the `--` of vitas train flags."""
    i = args.index("--") if "--" in args else len(args)
    return [*args[:i], "--dry-run", *args[i:]]


def fake_run(root: Path, rel: str, eval_json: dict | None = None, ckpts=(), config=True) -> Path:
    """A run folder in a given state (files as vitas train leaves them)."""
    d = root / rel
    (d / "checkpoints").mkdir(parents=True)
    if config:
        (d / "config.json").write_text("{}")
    for s in ckpts:
        for ext in ("json", "safetensors"):
            (d / "checkpoints" / f"step_{s:010d}.{ext}").write_text("x")
    if eval_json is not None:
        (d / "eval.json").write_text(json.dumps(eval_json))
    return d


# ---------------------------------------------------------------------------------------------
# the grid and the commands
# ---------------------------------------------------------------------------------------------
def test_grid_names_order_and_commands(tmp_path):
    sweep, a = parse_sweep(sweep_args(tmp_path, "--seeds", "1", "2", "--grid", "mu=0.01,0.1",
                                      "--grid", "lam=1", "--method-options", "k=5",
                                      "--cpus-per-trial", "3", *TINY))
    assert sweep.grid == {"mu": [0.01, 0.1], "lam": [1]} and a.cpus_per_trial == 3
    rels = [s.rel for s in sweep.runs()]
    assert len(rels) == 8 and rels[:4] == [  # seed-major, grid keys sorted in the name
        "insertion-easy/cnn-lam=1-mu=0.01/seed1", "insertion-easy/cnn-lam=1-mu=0.1/seed1",
        "insertion-easy/vitas-lam=1-mu=0.01/seed1", "insertion-easy/vitas-lam=1-mu=0.1/seed1"]
    spec = sweep.runs()[2]
    argv = sweep.train_argv(spec, 3)
    assert argv[0] == "train"
    joined = " ".join(argv)
    for part in ("--task insertion-easy", "--method vitas", "--seed 1", "--total-steps 2048",
                 "--preset cpu", "--max-train-minutes None", "--no-progress", "--num-envs 2",
                 "--method-options k=5 lam=1 mu=0.01", "--torch-threads 3",
                 f"--run-dir {tmp_path / spec.rel}"):
        assert part in joined, part
    assert sweep.resume_argv(spec) == ["train", "--resume", str(tmp_path / spec.rel),
                                       "--total-steps", "2048", "--eval-episodes", "2",
                                       "--no-progress"]
    assert sweep.fixed()["train"]["num_envs"] == 2 and "torch_threads" not in sweep.fixed()["train"]


def test_parse_grid():
    assert parse_grid(["lam=0.1, 1,100", "variant=paper,released"]) == {
        "lam": [0.1, 1, 100], "variant": ["paper", "released"]}
    for bad, msg in ((["lam"], "KEY=V1"), (["lam="], "no values"), (["1x=2"], "valid option"),
                     (["k=1", "k=2"], "given twice")):
        with pytest.raises(ValueError, match=msg):
            parse_grid(bad)


# ---------------------------------------------------------------------------------------------
# bad input: a clear error (exit 2) before anything starts
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args, msg", [
    (["--tasks", "no-such-task", "--methods", "vitas"], "unknown task 'no-such-task'"),
    (["--tasks", "insertion-easy", "--methods", "vitas", "vitaz"], "unknown method 'vitaz'"),
    (["--tasks", "insertion-easy", "--methods", "vitas", "--grid", "k=1",
      "--method-options", "k=5"], "both --grid axes and --method-options"),
    (["--tasks", "insertion-easy", "--methods", "vitas", "--", "--seed", "4"],
     "vitas sweep sets --seed itself"),
    (["--tasks", "insertion-easy", "--methods", "vitas", "--", "--eval-episodes", "0"],
     "eval.json exists"),
    (["--tasks", "insertion-easy", "--methods", "vitas", "--cpus-per-trial", "0"],
     "--cpus-per-trial 0 is invalid"),
])
def test_bad_input_exits_2_before_anything_starts(tmp_path, capsys, args, msg):
    root = tmp_path / "root"
    i = args.index("--") if "--" in args else len(args)
    assert main([*args[:i], "--total-steps", "1000", "--root", str(root), "--dry-run",
                 *args[i:]]) == 2
    assert msg in capsys.readouterr().err
    assert not root.exists()


def test_an_option_a_method_does_not_take_is_caught_by_building_it(tmp_path, capsys):
    root = tmp_path / "root"
    assert main(sweep_args(root, "--grid", "lam=0.1,1", methods=("vitas", "m3l"))) == 2
    err = capsys.readouterr().err
    assert "insertion-easy/m3l-lam=0.1: unknown option(s) ['lam'] for method 'm3l'" in err
    assert not root.exists()  # nothing written, Ray never started


def test_a_changed_task_default_is_caught_and_can_be_pinned(tmp_path, capsys):
    """sweep.json records every task option the runs get, defaults included: when a default
    changes between two calls (simulated: the record says 64 where insertion-easy's default is
    now 32) the sweep refuses the root and names the flag that keeps the grid; with that flag
    it is the same grid, however the options are spelled."""
    from vitas.envs.registry import recorded_options

    sweep, _ = parse_sweep(sweep_args(tmp_path, *TINY))
    write_record(sweep, ["first"])
    rec = json.loads((tmp_path / "sweep.json").read_text())
    assert rec["task_options"] == {"insertion-easy": recorded_options("insertion-easy")}
    rec["task_options"]["insertion-easy"]["image_size"] = 64
    (tmp_path / "sweep.json").write_text(json.dumps(rec))
    assert main(dry(sweep_args(tmp_path, *TINY))) == 2
    err = capsys.readouterr().err
    assert ("task option insertion-easy.image_size: recorded 64, now 32 "
            "(pass --env-options image_size=64 to keep the grid)") in err, err
    pinned = sweep_args(tmp_path, "--env-options", "image_size=64", *TINY)
    assert main(dry(pinned)) == 0, capsys.readouterr().err
    assert main(dry(sweep_args(tmp_path, "--env-options", "image_size=64", "noise=0.1", *TINY))) == 2
    assert "task option insertion-easy.noise: recorded 0.0, now 0.1" in capsys.readouterr().err
    # a record from before 2026-12-22 has no tactile_size: insertion-easy declares that such
    # runs had 32 (its default is 16 now), so the record is read as 32, not skipped
    rec["task_options"]["insertion-easy"]["image_size"] = 32
    del rec["task_options"]["insertion-easy"]["tactile_size"]
    (tmp_path / "sweep.json").write_text(json.dumps(rec))
    assert main(dry(sweep_args(tmp_path, *TINY))) == 2
    assert ("task option insertion-easy.tactile_size: recorded 32, now 16 (pass --env-options "
            "tactile_size=32 to keep the grid)") in capsys.readouterr().err
    assert main(dry(sweep_args(tmp_path, "--env-options", "tactile_size=32", *TINY))) == 0
    capsys.readouterr()
    # a record from before 2026-12-21 (no task_options) is still compared by its given options
    del rec["task_options"]
    (tmp_path / "sweep.json").write_text(json.dumps(rec))
    assert main(dry(sweep_args(tmp_path, *TINY))) == 0, capsys.readouterr().err
    assert main(dry(pinned)) == 2
    assert "env_options: recorded {}, now {'image_size': 64}" in capsys.readouterr().err


def test_a_changed_method_default_is_caught(tmp_path, capsys):
    """sweep.json records every method's options as built: when one would build differently
    now (simulated: the record says tau 0.2 where ViTaS's default is 0.1) the sweep refuses
    the root, since resumed runs would keep 0.2 and new runs start with 0.1."""
    sweep, _ = parse_sweep(sweep_args(tmp_path, *TINY))
    configs = check_builds(sweep)
    assert configs["insertion-easy"]["vitas"]["tau"] == 0.1 and "tau" in configs["insertion-easy"]["cnn"]
    write_record(sweep, ["first"], configs)
    assert main(dry(sweep_args(tmp_path, *TINY))) == 0, capsys.readouterr().err  # the same grid
    rec = json.loads((tmp_path / "sweep.json").read_text())
    assert rec["method_configs"] == configs
    rec["method_configs"]["insertion-easy"]["vitas"]["tau"] = 0.2
    (tmp_path / "sweep.json").write_text(json.dumps(rec))
    assert main(dry(sweep_args(tmp_path, *TINY))) == 2
    err = capsys.readouterr().err
    assert "a method default changed since" in err and "insertion-easy/vitas.tau: recorded 0.2, now 0.1" in err, err
    del rec["method_configs"]  # records from before 2026-12-21: nothing to compare
    (tmp_path / "sweep.json").write_text(json.dumps(rec))
    assert main(dry(sweep_args(tmp_path, *TINY))) == 0, capsys.readouterr().err


def test_a_root_holding_a_different_grid_is_an_error(tmp_path, capsys):
    sweep, _ = parse_sweep(sweep_args(tmp_path, *TINY))
    write_record(sweep, ["first"])
    # more tasks / methods / seeds on the same root are fine, and recorded
    more, _ = parse_sweep([*sweep_args(tmp_path, seeds=("1", "2"), methods=("cnn", "poe")), *TINY])
    check_record(more)
    write_record(more, ["second"])
    rec = json.loads((tmp_path / "sweep.json").read_text())
    assert rec["methods"] == ["cnn", "vitas", "poe"] and rec["seeds"] == [1, 2]
    assert len(rec["runs"]) == 5 and [i["command"] for i in rec["invocations"]] == [
        "vitas sweep first", "vitas sweep second"]
    for args, msg in (
        (sweep_args(tmp_path, *TINY, steps="4096"), "total_steps: recorded 2048, now 4096"),
        (sweep_args(tmp_path, "--preset", "paper", *TINY), "preset: recorded 'cpu', now 'paper'"),
        (sweep_args(tmp_path, "--method-options", "k=5", *TINY), "method_options: recorded {}"),
        (sweep_args(tmp_path, "--grid", "k=1,5", *TINY), "grid_keys: recorded [], now ['k']"),
        ([*sweep_args(tmp_path, *TINY), "--num-envs", "4"], "num_envs: recorded 2, now 4"),
    ):
        assert main(dry(args)) == 2
        err = capsys.readouterr().err
        assert f"root {tmp_path} holds a different grid" in err and msg in err, err
    # the same settings given differently (flag order, a default spelled out) are the same grid
    same = sweep_args(tmp_path, "--", "--eval-episodes", "2", "--update-epochs", "1",
                      "--num-steps", "64", "--checkpoint-every", "100", "--num-envs", "2",
                      "--minibatch-size", "64", "--frame-stack", "4")
    assert main(dry(same)) == 0


# ---------------------------------------------------------------------------------------------
# run-folder states, --dry-run, locks, failure records
# ---------------------------------------------------------------------------------------------
def test_classify_run_folders(tmp_path):
    assert classify(tmp_path / "missing").kind == "start"
    done = fake_run(tmp_path, "a", {"success_rate": 0.35, "step": 2048}, ckpts=(0, 2048))
    assert classify(done) == RunState("finished", 2048, "success 0.35")
    half = fake_run(tmp_path, "b", None, ckpts=(0, 512, 768))
    assert (classify(half).kind, classify(half).step) == ("resume", 768)
    corrupt = fake_run(tmp_path, "c", None, ckpts=(0, 512))
    (corrupt / "eval.json").write_text("{trunc")  # killed while writing: evaluated again
    assert classify(corrupt).kind == "resume"
    (half / "checkpoints" / "step_0000000768.safetensors").unlink()  # half-written checkpoint
    assert classify(half).step == 512
    early = fake_run(tmp_path, "d", None, ckpts=())  # killed before its step-0 checkpoint
    assert classify(early).kind == "start"
    (early / ERROR_FILE).write_text("failed")
    assert classify(early).note == "failed before"


def test_dry_run_prints_the_grid_and_what_would_happen_and_writes_nothing(tmp_path, capsys,
                                                                         monkeypatch):
    monkeypatch.setattr(sweep_module, "check_builds", lambda sweep: {})  # tested above
    root = tmp_path / "root"
    fake_run(root, "insertion-easy/cnn/seed1", {"success_rate": 0.35, "step": 2048}, (0, 2048))
    fake_run(root, "insertion-easy/vitas/seed1", None, (0, 512))
    fake_run(root, "insertion-easy/cnn/seed2", None, (), config=False)
    (root / "insertion-easy/cnn/seed2" / ERROR_FILE).write_text("boom")
    busy = RunSpec("insertion-easy", "vitas", 2, (("mu", 0.01),))
    lock = try_lock(house_path(root, "locks", busy, ".lock"))
    before = sorted(p for p in root.rglob("*"))
    try:
        assert main(sweep_args(root, "--grid", "mu=0.01", seeds=("1", "2")) + ["--dry-run"]) == 0
    finally:
        lock.close()
    out = capsys.readouterr().out.splitlines()
    assert out[0] == (f"sweep {root}: 1 task(s) x 2 method(s) x 1 grid point(s) x 2 seed(s) "
                      "= 4 runs")
    assert "  grid mu = 0.01" in out
    assert out[-6:] == [
        "  start   insertion-easy/cnn-mu=0.01/seed1",
        "  start   insertion-easy/vitas-mu=0.01/seed1",
        "  start   insertion-easy/cnn-mu=0.01/seed2",
        "  busy    insertion-easy/vitas-mu=0.01/seed2  (locked by another sweep)",
        "0 finished (skip), 0 to resume, 3 to start, 1 running elsewhere",
        "dry run: nothing started, nothing written"]
    capsys.readouterr()
    assert main(sweep_args(root, seeds=("1", "2"), methods=("cnn", "vitas")) + ["--dry-run"]) == 0
    assert capsys.readouterr().out.splitlines()[-6:-1] == [
        "  skip    insertion-easy/cnn/seed1  (success 0.35)",
        "  resume  insertion-easy/vitas/seed1  (from step 512)",
        "  start   insertion-easy/cnn/seed2  (failed before)",
        "  start   insertion-easy/vitas/seed2",
        "1 finished (skip), 1 to resume, 2 to start"]
    after = sorted(p for p in root.rglob("*"))
    assert after == before and not (root / "sweep.json").exists()


def _job(root: Path, spec: RunSpec, argv: list[str]) -> dict:
    return {"root": str(root), "run": spec.to_dict(), "threads": 1,
            "train_argv": argv, "resume_argv": ["train", "--resume", str(root / spec.rel)]}


def test_a_failing_run_is_recorded_in_its_folder_and_retried_later(tmp_path):
    """A genuine `vitas train` failure (an unknown task option: exit 2)."""
    spec = RunSpec("insertion-easy", "cnn", 1)
    argv = ["train", "--task", "insertion-easy", "--method", "cnn", "--env-options",
            "no_such_option=1", "--run-dir", str(tmp_path / spec.rel), "--no-progress"]
    r = run_trial(_job(tmp_path, spec, argv))
    assert r["status"] == "failed" and r["action"] == "start"
    assert r["error"].startswith("exit code 2: vitas train: error: unknown option(s)")
    err = (tmp_path / spec.rel / ERROR_FILE).read_text()
    assert "this run failed (exit code 2)" in err and "no_such_option" in err
    assert f"full log: {tmp_path / '_sweep/logs' / spec.rel}.log" in err
    # the next sweep retries it: the failure record alone is cleared, the run starts again
    assert classify(tmp_path / spec.rel).kind == "start"
    r = run_trial(_job(tmp_path, spec, argv))
    assert r["status"] == "failed"
    log = (tmp_path / "_sweep/logs" / f"{spec.rel}.log").read_text()
    assert log.count("=== ") == 2  # both attempts in the log


def test_a_locked_run_is_busy_and_a_finished_one_skipped(tmp_path):
    spec = RunSpec("insertion-easy", "cnn", 1)
    job = _job(tmp_path, spec, ["train", "--no-such-flag"])
    lock = try_lock(house_path(tmp_path, "locks", spec, ".lock"))
    try:
        assert run_trial(job)["status"] == "busy"
    finally:
        lock.close()
    fake_run(tmp_path, spec.rel, {"success_rate": 0.5, "step": 10}, (0, 10))
    r = run_trial(job)
    assert (r["status"], r["success_rate"]) == ("skipped", 0.5)


def test_stale_folder_without_checkpoint_is_cleared_but_unknown_files_stop_it(tmp_path):
    spec = RunSpec("insertion-easy", "cnn", 1)
    d = fake_run(tmp_path, spec.rel, None, ())  # config.json, empty checkpoints/
    (d / "metrics.jsonl").write_text("")
    launcher = [sys.executable, "-c", "import sys; print('ran', sys.argv[1:]); sys.exit(1)"]
    r = run_trial(_job(tmp_path, spec, ["train"]), launcher=launcher)
    assert r["status"] == "failed" and sorted(p.name for p in d.iterdir()) == [ERROR_FILE]
    (d / "notes.txt").write_text("mine")
    r = run_trial(_job(tmp_path, spec, ["train"]), launcher=launcher)
    assert r["status"] == "failed" and "holds files a sweep does not own" in r["error"]
    assert (d / "notes.txt").exists()


def test_a_stopped_trainer_is_interrupted_not_failed(tmp_path):
    spec = RunSpec("insertion-easy", "cnn", 1)
    launcher = [sys.executable, "-c", "import os, signal; os.kill(os.getpid(), signal.SIGTERM)"]
    r = run_trial(_job(tmp_path, spec, ["train"]), launcher=launcher)
    assert r["status"] == "interrupted" and not (tmp_path / spec.rel / ERROR_FILE).exists()


# ---------------------------------------------------------------------------------------------
# the real thing: local Ray, vitas train subprocesses
# ---------------------------------------------------------------------------------------------
def _vitas(args: list[str], timeout: int = 900) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "vitas.cli", *args], env=env, timeout=timeout,
                          capture_output=True, text=True, check=False)


def _steps(run: Path) -> list[int]:
    return [json.loads(ln)["step"] for ln in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_sweep_on_local_ray_skips_finished_runs_and_resumes_a_killed_one(tmp_path):
    root = tmp_path / "root"
    args = sweep_args(root, "--cpus-per-trial", "1", "--num-cpus", "2", *TINY)
    p = _vitas(["sweep", *args])
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "[sweep] start   insertion-easy/cnn/seed1 (start)" in p.stdout
    assert f"sweep {root}: 2 finished, 0 failed, 0 skipped" in p.stdout
    runs = [root / "insertion-easy" / m / "seed1" for m in ("cnn", "vitas")]
    for run in runs:
        ev = json.loads((run / "eval.json").read_text())
        assert ev["step"] == 2048 and ev["episodes"] == 2
        cfg = json.loads((run / "config.json").read_text())
        assert (cfg["max_train_minutes"], cfg["torch_threads"], cfg["num_envs"]) == (None, 1, 2)
    stamps = [(r / "eval.json").stat().st_mtime_ns for r in runs]

    # the same command again: both skipped, nothing trained, Ray not even started
    p = _vitas(["sweep", *args])
    assert p.returncode == 0, p.stderr[-3000:]
    assert "2 finished (skip), 0 to resume, 0 to start" in p.stdout
    assert f"sweep {root}: 0 finished, 0 failed, 2 skipped" in p.stdout
    assert [(r / "eval.json").stat().st_mtime_ns for r in runs] == stamps

    # a run killed mid-way: seed 2 of cnn, started with the sweep's own command, SIGKILLed
    # after its first periodic checkpoint (step 256 or later)
    sweep, _ = parse_sweep(sweep_args(root, "--cpus-per-trial", "1", *TINY, methods=("cnn",),
                                      seeds=("2",)))
    run = root / sweep.runs()[0].rel
    child = subprocess.Popen([sys.executable, "-m", "vitas.cli", *sweep.train_argv(
        sweep.runs()[0], 1)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.time() + 300
    while not (run / "checkpoints" / "step_0000000256.safetensors").exists():
        assert child.poll() is None and time.time() < deadline, "the run ended before the kill"
        time.sleep(0.05)
    time.sleep(0.5)
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert not (run / "eval.json").exists()
    ckpt = classify(run).step
    assert 256 <= ckpt < 2048
    before = (run / "metrics.jsonl").read_text().splitlines()

    p = _vitas(["sweep", *sweep_args(root, "--cpus-per-trial", "1", "--num-cpus", "2", *TINY,
                                     methods=("cnn",), seeds=("1", "2"))])
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert f"  resume  insertion-easy/cnn/seed2  (from step {ckpt})" in p.stdout
    assert f"sweep {root}: 1 finished, 0 failed, 1 skipped" in p.stdout
    steps = _steps(run)
    assert steps == sorted(set(steps)) and steps[-1] == 2048  # no step logged twice
    kept = [ln for ln in before if json.loads(ln)["step"] <= ckpt]
    assert (run / "metrics.jsonl").read_text().splitlines()[: len(kept)] == kept  # continued
    sessions = json.loads((run / "provenance.json").read_text())["sessions"]
    assert [s["event"] for s in sessions] == ["created", "resumed"]  # resumed, not restarted
    log = (root / "_sweep" / "logs" / "insertion-easy" / "cnn" / "seed2.log").read_text()
    assert f"resuming {run} from step_{ckpt:010d}" in log
    rec = json.loads((root / "sweep.json").read_text())
    assert rec["seeds"] == [1, 2] and len(rec["invocations"]) == 3
