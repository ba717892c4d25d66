"""`vitas report` on synthetic run folders with known numbers: the table cells, the aggregates
and their bootstrap bounds against hand-computed values, the paper's numbers beside ours, the
Table VI grid layout, and damaged folders reported as skipped (not a crash)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vitas.experiments.report import build, main, mean_band, read_metrics

REPS = 20_000


def write_run(root: Path, rel: str, task: str, method: str, seed: int, success: float | None,
              options: tuple[str, ...] = (), kwargs: dict | None = None, total: int = 1024,
              curve: tuple[float, ...] = (0.0, 0.5), **cfg) -> Path:
    """A run folder as `vitas train` writes it (the fields the report reads)."""
    d = root / rel
    d.mkdir(parents=True)
    config = {"task": task, "method": method, "seed": seed, "total_steps": total,
              "preset": "cpu", "num_envs": 2, "num_steps": 64, "update_epochs": 8,
              "frame_stack": 4, "eval_episodes": 20, "eval_deterministic": False,
              "method_options": list(options), "env_options": [], "run_dir": str(d),
              "torch_threads": seed, "method_kwargs": kwargs or {}, **cfg}
    (d / "config.json").write_text(json.dumps(config))
    steps = [total * (i + 1) // len(curve) for i in range(len(curve))]
    (d / "metrics.jsonl").write_text("".join(
        json.dumps({"step": s, "charts/success_rate": v, "charts/episodic_return": -100 + 100 * v})
        + "\n" for s, v in zip(steps, curve)))
    if success is not None:
        (d / "eval.json").write_text(json.dumps(
            {"success_rate": success, "mean_return": -50.0, "step": total, "episodes": 20}))
    return d


def table_i_root(root: Path) -> None:
    """vitas, cnn and concat on insertion-easy and door, 3 seeds, known success rates."""
    scores = {
        ("insertion-easy", "vitas"): (0.5, 0.6, 0.7), ("insertion-easy", "cnn"): (0.2, 0.2, 0.2),
        ("door", "vitas"): (1.0, 1.0, 1.0), ("door", "cnn"): (0.9, 1.0, 0.8),
        ("insertion-easy", "concat"): (0.3, 0.3, 0.3), ("door", "concat"): (0.3, 0.3, 0.3),
    }
    for (task, method), ss in scores.items():
        for seed, s in enumerate(ss, 1):
            write_run(root, f"{task}/{method}/seed{seed}", task, method, seed, s,
                      curve=(0.0, s / 2, s))


def _row(md: str, first: str) -> str:
    return next(ln for ln in md.splitlines() if ln.startswith(f"| {first} |"))


def test_table_cells_aggregates_and_bounds_match_hand_computed_values(tmp_path):
    table_i_root(tmp_path)
    s = build(tmp_path, tmp_path / "report", reps=REPS, seed=0, plots=False)
    md = (tmp_path / "report" / "table.md").read_text()
    assert s["columns"] == ["vitas", "concat", "cnn"] and s["rows"] == ["door", "insertion-easy"]
    # cells: mean ± sample std (%), (n); the best of the row bold
    assert _row(md, "insertion-easy") == (
        "| insertion-easy | **60.0 ± 10.0** (3) | 30.0 ± 0.0 (3) | 20.0 ± 0.0 (3) |")
    assert _row(md, "door") == "| door | **100.0 ± 0.0** (3) | 30.0 ± 0.0 (3) | 90.0 ± 10.0 (3) |"
    # the paper's numbers under each task (Table I; insertion-easy shows Insertion as a proxy)
    assert _row(md, "paper: Door") == (
        "| paper: Door | 100.0 (Table I ViTaS) | 100.0 (Table I Concat) | – |")
    assert _row(md, "paper: Insertion (proxy: another task)").startswith(
        "| paper: Insertion (proxy: another task) | 98.2 (Table I ViTaS) | 19.3 (Table I Concat)")
    cell = s["cells"]["door"]["vitas"]
    assert cell["n"] == 3 and cell["paper"]["table"] == "Table I" and cell["paper"]["value"] == 100.0

    agg = s["aggregates"]
    # vitas: task means 0.6 and 1.0; all six runs 0.5 .6 .7 1 1 1, IQM drops one each end
    assert agg["vitas"]["mean"][0] == pytest.approx(0.8)
    assert agg["vitas"]["median"][0] == pytest.approx(0.8)
    assert agg["vitas"]["iqm"][0] == pytest.approx((0.6 + 0.7 + 1.0 + 1.0) / 4)
    # identical scores: every interval collapses to the value
    for k in ("mean", "median", "iqm"):
        assert agg["concat"][k] == pytest.approx([0.3, 0.3, 0.3])
    # cnn: insertion-easy constant 0.2; door's resampled mean of {0.8, 0.9, 1.0} has
    # P(0.8) = P(1.0) = 1/27 > 2.5%, so its interval is [0.8, 1.0] and the mean's [0.5, 0.6]
    assert agg["cnn"]["mean"] == pytest.approx([0.55, 0.5, 0.6])
    assert agg["cnn"]["tasks"] == 2 and agg["cnn"]["runs"] == 6
    # P(vitas > cnn): insertion-easy 1; door 2.5/3 (ties with cnn's 1.0 count half).
    # Resampled: insertion-easy stays 1, door is 1 - k/6 with k ~ Bin(3, 1/3) draws of 1.0;
    # P(k=3) = 1/27 > 2.5%: the interval is [(1 + 0.5) / 2, 1] = [0.75, 1.0]
    assert s["poi"]["cnn"]["poi"] == pytest.approx([(1 + 2.5 / 3) / 2, 0.75, 1.0])
    assert s["poi"]["concat"]["poi"] == pytest.approx([1.0, 1.0, 1.0])
    assert "P(vitas > method)" in md and "0.92 [0.75, 1.00]" in md

    tex = (tmp_path / "report" / "table.tex").read_text()
    assert r"\textbf{60.0 $\pm$ 10.0} (3)" in tex and r"\toprule" in tex
    assert "insertion-easy" in tex and r"P(vitas $>$ method)" in tex
    assert r"mean [95\% CI]" in tex and "95% CI" not in tex  # % starts a LaTeX comment


def test_per_run_table_known_numbers(tmp_path):
    # curve at steps 250 / 500 / 750 / 1000 of total 1000: 0.0, 0.2, 0.6, 0.9
    d = write_run(tmp_path, "door/vitas/seed1", "door", "vitas", 1, 0.75, total=1000,
                  curve=(0.0, 0.2, 0.6, 0.9))
    ev = json.loads((d / "eval.json").read_text())
    (d / "eval.json").write_text(json.dumps({**ev, "successes": 15, "episodes": 20}))
    # records at 500 / 1000: nothing before 500; 600 -> 0.1 + 0.2 * 100/500 = 0.14
    write_run(tmp_path, "door/cnn/seed2", "door", "cnn", 2, 0.5, total=1000, curve=(0.1, 0.3))
    s = build(tmp_path, tmp_path / "r", reps=100, plots=False)
    run = next(r for r in s["runs"] if r["method"] == "vitas")
    # 0.2 of 1000 = step 200: before the first record (250) -> None; 400: 0.0 + 0.2 * 150/250
    # = 0.12; 600: 0.2 + 0.4 * 100/250 = 0.36
    assert run["training_success_at"]["0.2"] is None
    assert run["training_success_at"]["0.4"] == pytest.approx(0.12)
    assert run["training_success_at"]["0.6"] == pytest.approx(0.36)
    assert run["max_training_success"] == pytest.approx(0.9)
    assert (run["successes"], run["episodes"]) == (15, 20)
    assert run["wilson95"] == pytest.approx([0.5313, 0.8881], abs=1e-4)  # Wilson, 15/20
    cnn = next(r for r in s["runs"] if r["method"] == "cnn")
    assert "successes" not in cnn and cnn["first_step_at_threshold"] is None
    md = (tmp_path / "r" / "table.md").read_text()
    assert _row(md, "vitas, seed 1 (door)") == (
        "| vitas, seed 1 (door) | 15/20 = 75% (53-89%) | – / 12% / 36% (90%) | 1,000 | 1,000 |")
    assert _row(md, "cnn, seed 2 (door)") == (
        "| cnn, seed 2 (door) | 50% | – / – / 14% (30%) | never | 1,000 |")


def test_small_samples_get_a_caution_that_names_the_smallest_cell(tmp_path):
    table_i_root(tmp_path / "a")  # 3 runs per cell
    s = build(tmp_path / "a", tmp_path / "ra", reps=100, plots=False)
    assert s["bootstrap"]["min_runs_per_cell"] == 3
    assert "smallest cell has 3 run(s)" in (tmp_path / "ra" / "table.md").read_text()
    assert "zero width" not in s["bootstrap"]["small_n_caution"]
    write_run(tmp_path / "a", "door/vtt/seed1", "door", "vtt", 1, 0.4)  # n = 1
    s = build(tmp_path / "a", tmp_path / "ra", reps=100, plots=False)
    assert s["bootstrap"]["min_runs_per_cell"] == 1 and "zero width" in s["bootstrap"]["small_n_caution"]
    for seed in range(1, 6):  # 5 seeds in every cell: no caution
        write_run(tmp_path / "b", f"door/vitas/seed{seed}", "door", "vitas", seed, 0.1 * seed)
    s = build(tmp_path / "b", tmp_path / "rb", reps=100, plots=False)
    assert s["bootstrap"]["small_n_caution"] is None
    assert "Caution" not in (tmp_path / "rb" / "table.md").read_text()


def test_missing_or_corrupt_files_are_listed_as_skipped(tmp_path, capsys):
    table_i_root(tmp_path)
    write_run(tmp_path, "door/vtt/seed1", "door", "vtt", 1, None)  # no eval.json: unfinished
    bad = write_run(tmp_path, "door/m3l/seed1", "door", "m3l", 1, 0.5)
    (bad / "eval.json").write_text("{not json")
    bad2 = write_run(tmp_path, "door/poe/seed1", "door", "poe", 1, 0.5)
    (bad2 / "config.json").write_text("")
    odd = write_run(tmp_path, "door/mvitac/seed1", "door", "mvitac", 1, 0.5)
    (odd / "eval.json").write_text(json.dumps({"success_rate": 1.7}))
    early = write_run(tmp_path, "door/convitac/seed1", "door", "convitac", 1, 0.5, total=4096)
    (early / "eval.json").write_text(json.dumps({"success_rate": 0.5, "step": 1024}))
    failed = tmp_path / "door" / "vitas-no-cvae" / "seed1"
    failed.mkdir(parents=True)
    (failed / "sweep_error.txt").write_text("vitas sweep: this run failed (exit code 2)\n...")
    nocurve = write_run(tmp_path, "insertion-easy/vtt/seed1", "insertion-easy", "vtt", 1, 0.25)
    (nocurve / "metrics.jsonl").unlink()
    halfcurve = write_run(tmp_path, "insertion-easy/vtt/seed2", "insertion-easy", "vtt", 2, 0.75)
    with open(halfcurve / "metrics.jsonl", "a") as f:
        f.write('{"step": 99, "charts/succ')  # a killed writer's partial line
    (tmp_path / "_sweep" / "logs").mkdir(parents=True)  # the sweep's own files: not runs
    (tmp_path / "_sweep" / "logs" / "config.json").write_text("{}")

    assert main([str(tmp_path), "--reps", "200", "--no-plots"]) == 0
    err = capsys.readouterr().err
    s = json.loads((tmp_path / "report" / "summary.json").read_text())
    skipped = {x["folder"]: x["reason"] for x in s["skipped"]}
    assert skipped == {
        "door/vtt/seed1": "not finished: no eval.json",
        "door/m3l/seed1": skipped["door/m3l/seed1"],
        "door/poe/seed1": skipped["door/poe/seed1"],
        "door/mvitac/seed1": "eval.json has no success_rate in [0, 1] (got 1.7)",
        "door/convitac/seed1": "evaluated at step 1024 < total_steps 4096 (stopped early)",
        "door/vitas-no-cvae/seed1": "no config.json; vitas sweep: this run failed (exit code 2)",
    }
    assert skipped["door/m3l/seed1"].startswith("eval.json is corrupt")
    assert skipped["door/poe/seed1"].startswith("config.json is corrupt")
    assert all(f"skipped {k}" in err for k in skipped)
    md = (tmp_path / "report" / "table.md").read_text()
    assert "## Skipped run folders" in md and "`door/m3l/seed1`: eval.json is corrupt" in md
    # the runs with a damaged or missing metrics.jsonl still count in the table (eval.json)
    assert s["cells"]["insertion-easy"]["vtt"]["scores"] == [0.25, 0.75]
    assert any("insertion-easy/vtt/seed1: no metrics.jsonl" in n for n in s["notes"])
    assert any("1 corrupt line(s)" in n for n in s["notes"])
    assert len(s["runs"]) == 20


def test_grid_is_laid_out_as_table_vi_with_the_papers_numbers(tmp_path):
    """--grid lam=... with mu=0.1 on egg-rotate: rows tasks, columns lambda, paper Table VI."""
    for lam, ss in ((0.1, (0.2, 0.4)), (1, (0.5, 0.7)), (10, (0.1, 0.1))):
        for seed, s in enumerate(ss, 1):
            write_run(tmp_path, f"egg-rotate/vitas-lam={lam}/seed{seed}", "egg-rotate", "vitas",
                      seed, s, options=(f"lam={lam}", "mu=0.1"),
                      kwargs={"lam": lam, "mu": 0.1, "encoder_size": "small"})
    (tmp_path / "sweep.json").write_text(json.dumps({"fixed": {"grid_keys": ["lam"]}}))
    s = build(tmp_path, tmp_path / "out", reps=200, plots=False)
    md = (tmp_path / "out" / "table.md").read_text()
    assert s["axes"] == ["lam"] and s["columns"] == ["vitas lam=0.1", "vitas lam=1", "vitas lam=10"]
    assert "| vitas: lam = | 0.1 | 1 | 10 |" in md
    assert _row(md, "egg-rotate") == (
        "| egg-rotate | 30.0 ± 14.1 (2) | **60.0 ± 14.1** (2) | 10.0 ± 0.0 (2) |")
    assert "| paper: Egg Rotate | 57.9 (Table VI lambda=0.1) | 85.7 (Table VI lambda=1 mu=0.1) | " \
           "55.2 (Table VI lambda=10) |" in md
    assert s["reference"] is None and s["poi"] == {}  # no plain `vitas` column


def test_two_axis_grid_has_one_block_per_task(tmp_path):
    for lam in (0.1, 1):
        for mu in (0.01, 0.1):
            write_run(tmp_path, f"block-rotate/vitas-lam={lam}-mu={mu}/seed1", "block-rotate",
                      "vitas", 1, lam * mu, options=(f"lam={lam}", f"mu={mu}"),
                      kwargs={"lam": lam, "mu": mu})
    build(tmp_path, tmp_path / "out", reps=100, plots=False)
    md = (tmp_path / "out" / "table.md").read_text()
    assert "| block-rotate, vitas: lam \\ mu = | 0.01 | 0.1 |" in md
    assert "| 0.1 | 0.1 (1) | 1.0 (1) [paper 74.0] |" in md  # lambda 0.1 with mu 0.1
    assert "| 1 | 1.0 (1) [paper 60.3] | **10.0** (1) [paper 93.3] |" in md


def test_settings_that_differ_split_columns(tmp_path):
    write_run(tmp_path, "a/s1", "insertion-easy", "cnn", 1, 0.5, total=1024)
    write_run(tmp_path, "b/s1", "insertion-easy", "cnn", 1, 0.7, total=2048)
    s = build(tmp_path, tmp_path / "report", reps=100, plots=False)
    assert s["column_settings"] == ["total_steps"]
    assert s["columns"] == ["cnn total_steps=1024", "cnn total_steps=2048"]


def test_the_task_options_record_does_not_split_columns(tmp_path):
    # runs since 2026-12-21 record every task option (config.json "task_options"): it differs
    # between tasks and is absent in older runs, and must not turn one method into two columns
    write_run(tmp_path, "a/s1", "insertion-easy", "cnn", 1, 0.5)
    write_run(tmp_path, "b/s1", "insertion-easy", "cnn", 2, 0.7, task_options={"image_size": 32})
    write_run(tmp_path, "c/s1", "lift", "cnn", 1, 0.9, task_options={"image_size": 64})
    s = build(tmp_path, tmp_path / "report", reps=100, plots=False)
    assert s["column_settings"] == [] and s["columns"] == ["cnn"]


def test_curves_png_and_svg_and_the_band(tmp_path):
    table_i_root(tmp_path)
    s = build(tmp_path, tmp_path / "report", reps=200)
    names = sorted(Path(f).name for f in s["figures"])
    assert names == ["aggregate.png", "aggregate.svg", "door.png", "door.svg",
                     "insertion-easy.png", "insertion-easy.svg"]
    assert all(Path(f).stat().st_size > 1000 for f in s["figures"])
    assert (tmp_path / "report" / "curves" / "door.png").read_bytes()[:4] == b"\x89PNG"
    md = (tmp_path / "report" / "table.md").read_text()
    assert "![door](curves/door.png)" in md and "min-max over seeds" in md


def test_mean_band_over_seeds_on_a_common_step_grid(tmp_path):
    from vitas.experiments.report import collect

    write_run(tmp_path, "s1", "door", "cnn", 1, 0.5, curve=(0.0, 0.2, 0.4, 0.6))
    write_run(tmp_path, "s2", "door", "cnn", 2, 0.5, curve=(0.2, 0.4, 0.6, 0.8))
    runs = collect(tmp_path).runs
    xs, m, lo, hi = mean_band(runs, "charts/success_rate")
    assert list(xs) == [256, 512, 768, 1024]
    assert list(m) == pytest.approx([0.1, 0.3, 0.5, 0.7])
    assert list(lo) == pytest.approx([0.0, 0.2, 0.4, 0.6])
    assert list(hi) == pytest.approx([0.2, 0.4, 0.6, 0.8])


def test_read_metrics_skips_bad_lines(tmp_path):
    p = tmp_path / "metrics.jsonl"
    p.write_text('{"step": 1, "x": 1}\n[1, 2]\n{"step": "two"}\n\n{"step": 3}\n{"st')
    recs, note = read_metrics(p)
    assert [r["step"] for r in recs] == [1, 3] and note.startswith("metrics.jsonl: 3 corrupt")


def test_a_folder_without_runs_and_a_missing_folder(tmp_path, capsys):
    assert main([str(tmp_path), "--no-plots"]) == 0
    s = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert s["runs"] == [] and s["columns"] == []
    assert main([str(tmp_path / "nope")]) == 2
    assert "is not a folder" in capsys.readouterr().err


def test_learning_speed_table_known_areas_and_first_steps(tmp_path):
    """Mean training success = trapezoid area / step range; first step at >= 80%; n = 1 cells
    have no std; a run without a curve has no learning speed (its cell is '–')."""
    # steps 1000, 2000, 3000, 4000
    write_run(tmp_path, "a/vitas/seed1", "door", "vitas", 1, 1.0, total=4000,
              curve=(0.0, 0.4, 0.8, 1.0))  # (0.2 + 0.6 + 0.9) * 1000 / 3000 = 0.5667, at 3000
    write_run(tmp_path, "a/vitas/seed2", "door", "vitas", 2, 0.5, total=4000,
              curve=(0.2, 0.2, 0.2, 0.2))  # 0.2, never
    write_run(tmp_path, "a/cnn/seed1", "door", "cnn", 1, 1.0, total=4000,
              curve=(1.0, 1.0, 1.0, 1.0))  # 1.0, at 1000
    d = write_run(tmp_path, "b/cnn/seed1", "lift", "cnn", 1, 1.0, total=4000)
    (d / "metrics.jsonl").write_text("not json\n")  # kept for the final table, no curve
    s = build(tmp_path, tmp_path / "report", reps=REPS, seed=0, plots=False)
    md = (tmp_path / "report" / "table.md").read_text()
    speed = md[md.index("## Learning speed"):]
    sd = abs(0.5 + 2 / 30 - 0.2) / 2 ** 0.5  # sample std of two values
    assert _row(speed, "door") == (
        f"| door | {100 * (0.5 + 2 / 30 + 0.2) / 2:.1f} ± {100 * sd:.1f} (2); 3k / never "
        "| **100.0** (1); 1k |")
    assert _row(speed, "lift") == "| lift | – | – |"
    assert _row(md, "lift") == "| lift | – | **100.0** (1) |"  # the final-success table keeps it
    ls = s["learning_speed"]
    assert ls["threshold"] == 0.8
    assert ls["cells"]["door"]["vitas"]["scores"] == pytest.approx([0.5 + 2 / 30, 0.2])
    assert "cnn" not in ls["cells"]["lift"]
    assert ls["aggregates"]["cnn"]["runs"] == 1 and ls["aggregates"]["cnn"]["tasks"] == 1
    assert ls["aggregates"]["vitas"]["mean"][0] == pytest.approx((0.5 + 2 / 30 + 0.2) / 2)
    assert ls["poi"]["cnn"]["poi"] == pytest.approx([0.0, 0.0, 0.0])  # both below cnn's 1.0
    runs = {r["rel"]: r for r in s["runs"]}
    assert runs["a/vitas/seed1"]["first_step_at_threshold"] == 3000
    assert runs["a/vitas/seed2"]["first_step_at_threshold"] is None
    assert runs["b/cnn/seed1"]["mean_training_success"] is None
    tex = (tmp_path / "report" / "table.tex").read_text()
    assert "% learning speed" in tex and r"(2); 3k / never" in tex


def test_ablations_are_laid_out_as_table_v_with_its_numbers(tmp_path):
    """Plain vitas (V), two ablation methods and vitas k=1 (K1) on insertion-easy: the ablation
    table has them in the paper's column order with Table V's Insertion row (a proxy) under it,
    in both the final-success and the learning-speed sections; cnn is not an ablation."""
    spec = {("vitas", ()): (0.9, 0.7), ("vitas-no-cvae", ()): (1.0, 0.8),
            ("vitas-no-tactile", ()): (0.5,), ("vitas", ("k=1",)): (0.3, 0.2),
            ("cnn", ()): (1.0,)}
    for (method, opts), ss in spec.items():
        name = "-".join([method, *opts])
        for seed, s in enumerate(ss, 1):
            write_run(tmp_path, f"insertion-easy/{name}/seed{seed}", "insertion-easy", method,
                      seed, s, options=opts, curve=(0.0, s))
    s = build(tmp_path, tmp_path / "out", reps=200, plots=False)
    md = (tmp_path / "out" / "table.md").read_text()
    assert s["ablation_columns"] == {"V": "vitas", "TA": "vitas-no-tactile",
                                     "C": "vitas-no-cvae", "K1": "vitas k=1"}
    final = md[md.index("### Ablations"):md.index("## Across")]
    assert "| task | V (vitas) | TA (vitas-no-tactile) | C (vitas-no-cvae) | K1 (vitas k=1) |" in final
    assert _row(final, "insertion-easy") == (
        "| insertion-easy | 80.0 ± 14.1 (2) | 50.0 (1) | **90.0 ± 14.1** (2) | 25.0 ± 7.1 (2) |")
    # Table V, row Insertion: V 99.2, TA 88.1, C 71.1, K1 83.3 (not Table I's 98.2 for V)
    assert _row(final, "paper: Insertion (proxy: another task)") == (
        "| paper: Insertion (proxy: another task) | 99.2 | 88.1 | 71.1 | 83.3 |")
    speed = md[md.index("## Learning speed"):]
    abl_speed = speed[speed.index("Ablations (Table V columns)"):]
    # curve (0, s) at steps 512 / 1024: mean training success s / 2; vitas seeds 0.45, 0.35
    assert _row(abl_speed, "insertion-easy").startswith("| insertion-easy | 40.0 ± 7.1 (2); ")
    assert "paper:" not in abl_speed[:abl_speed.index("| method |")]  # no paper learning speed
    tex = (tmp_path / "out" / "table.tex").read_text()
    assert r"K1 (vitas k=1)" in tex and "99.2" in tex


def test_no_ablation_table_without_plain_vitas_or_without_an_ablation(tmp_path):
    table_i_root(tmp_path)  # vitas, cnn, concat: no ablation
    s = build(tmp_path, tmp_path / "a", reps=200, plots=False)
    assert s["ablation_columns"] == {} and "### Ablations" not in (tmp_path / "a" / "table.md").read_text()
    only = tmp_path / "only"
    write_run(only, "door/vitas-no-cvae/seed1", "door", "vitas-no-cvae", 1, 0.5)
    s = build(only, only / "a", reps=200, plots=False)
    assert s["ablation_columns"] == {}
