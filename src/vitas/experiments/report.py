"""``vitas report DIR [--out OUT]``: paper-style tables, aggregate statistics and learning curves
of the run folders under DIR (a ``vitas sweep`` root, or any folder of ``vitas train`` runs).

It reads run folders only: config.json (task, method, seed, options, settings), eval.json (the
final evaluation: ``success_rate``, ``mean_return``, ``step``) and metrics.jsonl (the curves:
``step``, ``charts/success_rate``, ``charts/episodic_return``). A folder with a missing or
corrupt file is listed as skipped with the reason. It writes into OUT (default DIR/report):

* ``table.md`` (the whole report) and ``table.tex`` (the tables, booktabs): rows = tasks,
  columns = methods, cell = final success rate (%) mean +- sample std (ddof=1) over seeds, ``n``
  seeds, the best mean per row in bold; under each task the paper's numbers where the paper has
  that row and column (``vitas.experiments.paper_results``). A method-option grid (``vitas sweep
  --grid``) is laid out as the paper's Table VI: one axis -> rows tasks, columns its values; two
  axes -> per task, rows the first axis, columns the second.
  Ablation columns (``vitas-no-tactile``, ``vitas k=1``, ...) beside plain ``vitas`` are also
  laid out as the paper's Table V, under its column codes and with its numbers
  (``vitas.experiments.tables.ablation_table``).
* aggregates across tasks and seeds per column: mean, median, IQM with 95% stratified bootstrap
  intervals, and the probability of improvement of the reference (``vitas``) over every other
  column with its interval (``vitas.experiments.stats``);
* learning speed, for where final success saturates: per cell the mean training success over
  the run (the area under metrics.jsonl's success curve over its step range) mean +- std, and
  each seed's first step at >= 80% training success; its aggregates and probability of
  improvement as above;
* ``curves/<task>.png|svg``: training success and return against environment steps, the mean
  over seeds with a shaded min-max band; ``aggregate.png|svg``: the aggregates' intervals;
* a per-run table (``vitas.experiments.run_table``): each run's final evaluation with its Wilson
  interval, its training success at 20 / 40 / 60% of total_steps and its maximum;
* ``summary.json``: every number above, machine-readable.

Columns never mix settings: any config setting (total steps, preset, a PPO field) or method
option that differs between runs splits them into separate columns (``vitas lam=0.5``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vitas.checkpoint import atomic_write_text
from vitas.config import parse_kv, run_command
from vitas.experiments.figures import (
    RETURN,
    STEP,
    SUCCESS,
    mean_band,
    plot_aggregates,
    plot_curves,
    series,
)
from vitas.experiments.paper_results import SOURCE, PaperCell, paper_cell
from vitas.experiments.run_table import run_numbers, run_rows
from vitas.experiments.stats import (
    DEFAULT_REPS,
    bootstrap_aggregates,
    probability_of_improvement_interval,
)
from vitas.experiments.tables import (
    ablation_columns,
    ablation_table,
    bold,
    cell_stats,
    cell_text,
    dash,
    esc,
    pct,
    render,
    row_cells,
)
from vitas.experiments.trial import ERROR_FILE, NOT_FIXED

__all__ = ["RETURN", "STEP", "SUCCESS", "build", "collect", "main", "mean_band", "read_metrics"]
MARKERS = ("config.json", "eval.json", "metrics.jsonl", ERROR_FILE)
# task_options: every task option of the run (since 2026-12-21); tasks are rows, and the options
# given (env_options) split rows, so the full record must not split columns
IGNORED = NOT_FIXED | {"method_kwargs", "task_options", "run_dir", "eval_deterministic"}
# column order: the paper's (Table I, then Table V), then the rest alphabetically
METHOD_ORDER = ("vitas", "mvitac", "convitac", "m3l", "poe", "vtt", "concat", "cnn",
                "vitas-no-tactile", "vitas-unified", "vitas-no-contrastive", "vitas-no-cvae",
                "vitas-time-contrastive")


@dataclass
class Run:
    rel: str
    task: str
    method: str
    seed: int
    config: dict[str, Any]
    success: float
    mean_return: float | None
    step: int | None
    overrides: dict[str, Any]
    env: dict[str, Any]
    metrics: list[dict[str, Any]] | None = None
    label: str = ""
    row: str = ""
    auc: float | None = None  # learning_speed(): mean training success over the run
    first_hit: int | None = None  # learning_speed(): first step at >= THRESHOLD
    evaluation: dict[str, Any] = field(default_factory=dict)  # eval.json's counts


# the learning-speed table: where final success saturates (every method at 100% on an easy task),
# how fast a method gets there still separates methods; 0.8 is the CPU issue's "80% by N steps"
THRESHOLD = 0.8


def learning_speed(run: Run) -> tuple[float | None, int | None]:
    """(mean training success over the run, first step whose training success >= THRESHOLD).

    The mean is the area under the training-success curve (metrics.jsonl, trapezoid rule) between
    its first and last record divided by that range: the curve's average height, 1.0 for a run
    that succeeds from its first record on. The step is None when the curve never reaches
    THRESHOLD; both are None without a curve.
    """
    ser = series(run, SUCCESS)
    if ser is None:
        return None, None
    xs, ys = ser
    span = float(xs[-1] - xs[0])
    area = float(np.sum((ys[1:] + ys[:-1]) / 2 * np.diff(xs)) / span) if span > 0 else float(ys[0])
    hit = np.flatnonzero(ys >= THRESHOLD)
    return area, (int(xs[hit[0]]) if hit.size else None)


@dataclass
class Report:
    runs: list[Run] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (folder, reason)
    notes: list[str] = field(default_factory=list)
    axes: list[str] = field(default_factory=list)  # method-option grid axes
    split: list[str] = field(default_factory=list)  # config fields that split columns


# ---------------------------------------------------------------------------------------------
# reading run folders
# ---------------------------------------------------------------------------------------------
def find_run_dirs(root: Path, out: Path | None = None) -> list[Path]:
    """Folders under ``root`` holding a run file (not below one; ``_*``, ``.*`` and ``out``
    are left out)."""
    found = []

    def walk(d: Path) -> None:
        if any((d / m).is_file() for m in MARKERS):
            found.append(d)
            return
        for c in sorted(p for p in d.iterdir() if p.is_dir()):
            if c.name.startswith(("_", ".")) or (out is not None and c.resolve() == out):
                continue
            walk(c)

    walk(root)
    return found


def _json(path: Path) -> tuple[Any, str]:
    if not path.is_file():
        return None, f"no {path.name}"
    try:
        return json.loads(path.read_text("utf-8")), ""
    except (OSError, ValueError) as e:
        return None, f"{path.name} is corrupt ({e})"


def read_metrics(path: Path) -> tuple[list[dict[str, Any]] | None, str]:
    """(records with an integer step, note); None when there is no usable record."""
    if not path.is_file():
        return None, "no metrics.jsonl: no curve"
    recs, bad = [], 0
    for line in path.read_text("utf-8", "replace").splitlines():
        if not line.strip():
            continue
        try:
            r = json.loads(line)
        except ValueError:
            r = None
        if isinstance(r, dict) and isinstance(r.get(STEP), int):
            recs.append(r)
        else:
            bad += 1
    if not recs:
        return None, f"metrics.jsonl has no valid record ({bad} corrupt lines): no curve"
    return recs, (f"metrics.jsonl: {bad} corrupt line(s) left out" if bad else "")


def load_run(path: Path, root: Path) -> Run | tuple[str, str]:
    """The run in ``path``, or (folder, reason) when it cannot be reported."""
    rel = str(path.relative_to(root)) if path != root else path.name
    err = path / ERROR_FILE
    failed = ""
    if err.is_file():
        first = err.read_text("utf-8", "replace").splitlines()[:1]
        failed = f"; {first[0] if first else 'a sweep recorded a failure'}"
    cfg, why = _json(path / "config.json")
    if why or not isinstance(cfg, dict):
        return rel, (why or "config.json is not an object") + failed
    try:
        task, method, seed = str(cfg["task"]), str(cfg["method"]), int(cfg["seed"])
        overrides = parse_kv(cfg.get("method_options") or [], "method_options")
        env = parse_kv(cfg.get("env_options") or [], "env_options")
    except (KeyError, TypeError, ValueError) as e:
        return rel, f"config.json lacks task / method / seed or has bad options ({e})"
    ev, why = _json(path / "eval.json")
    if why:
        return rel, ("not finished: " if not failed and why.startswith("no ") else "") + why + failed
    sr = ev.get("success_rate") if isinstance(ev, dict) else None
    if not (isinstance(sr, (int, float)) and 0.0 <= sr <= 1.0):
        return rel, f"eval.json has no success_rate in [0, 1] (got {sr!r})"
    step, total = ev.get("step"), cfg.get("total_steps")
    if isinstance(step, int) and isinstance(total, int) and step < total:
        return rel, f"evaluated at step {step} < total_steps {total} (stopped early)"
    ret = ev.get("mean_return")
    counts = {k: ev[k] for k in ("successes", "episodes") if isinstance(ev.get(k), int)}
    return Run(rel, task, method, seed, cfg, float(sr),
               float(ret) if isinstance(ret, (int, float)) else None,
               step if isinstance(step, int) else None, overrides, env, evaluation=counts)


def _fmt(v: Any) -> str:
    return json.dumps(v) if not isinstance(v, str) else v


def _order(v: Any) -> tuple:
    if isinstance(v, bool) or v is None:
        return (0, str(v))
    return (1, float(v), "") if isinstance(v, (int, float)) else (2, 0.0, str(v))


def collect(root: Path, out: Path | None = None) -> Report:
    """Read every run folder under ``root`` and give each run its row and column label."""
    rep = Report()
    for d in find_run_dirs(root, out):
        r = load_run(d, root)
        if isinstance(r, Run):
            r.metrics, note = read_metrics(d / "metrics.jsonl")
            r.auc, r.first_hit = learning_speed(r)
            if note:
                rep.notes.append(f"{r.rel}: {note}")
            rep.runs.append(r)
        else:
            rep.skipped.append(r)
    runs = rep.runs
    keys = sorted({k for r in runs for k in r.config} - IGNORED)
    rep.split = [k for k in keys if len({_fmt(r.config.get(k)) for r in runs}) > 1]
    by_method: dict[str, list[Run]] = defaultdict(list)
    for r in runs:
        by_method[r.method].append(r)
    axes = {k for rs in by_method.values() for k in {k for r in rs for k in r.overrides}
            if len({_fmt(r.overrides.get(k, "<unset>")) for r in rs}) > 1}
    recorded, _ = _json(root / "sweep.json")
    grid_keys = recorded.get("fixed", {}).get("grid_keys", []) if isinstance(recorded, dict) else []
    rep.axes = [k for k in grid_keys if k in axes] + sorted(axes - set(grid_keys))
    by_task: dict[str, list[Run]] = defaultdict(list)
    for r in runs:
        by_task[r.task].append(r)
    for r in runs:
        opts = [f"{k}={_fmt(r.overrides[k])}" for k in rep.axes if k in r.overrides]
        opts += [f"{k}={_fmt(r.config.get(k))}" for k in rep.split]
        r.label = " ".join([r.method, *opts])
        env_axes = sorted(k for k in {k for x in by_task[r.task] for k in x.env}
                          if len({_fmt(x.env.get(k, "<unset>")) for x in by_task[r.task]}) > 1)
        r.row = " ".join([r.task, *(f"{k}={_fmt(r.env[k])}" for k in env_axes if k in r.env)])
    return rep


# ---------------------------------------------------------------------------------------------
# cells, aggregates
# ---------------------------------------------------------------------------------------------
def _label_key(rep: Report, runs: list[Run]) -> Any:
    r = runs[0]
    m = METHOD_ORDER.index(r.method) if r.method in METHOD_ORDER else len(METHOD_ORDER)
    return (m, r.method, [_order(r.overrides.get(k)) for k in rep.axes if k in r.overrides],
            [_order(r.config.get(k)) for k in rep.split])


def cells(rep: Report) -> tuple[list[str], list[str], dict[tuple[str, str], list[Run]]]:
    """(rows, columns, (row, column) -> its runs sorted by seed)."""
    grid: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for r in rep.runs:
        grid[(r.row, r.label)].append(r)
    for v in grid.values():
        v.sort(key=lambda r: r.seed)
    by_label: dict[str, list[Run]] = defaultdict(list)
    for r in rep.runs:
        by_label[r.label].append(r)
    cols = sorted(by_label, key=lambda c: _label_key(rep, by_label[c]))
    rows = sorted({r.row for r in rep.runs})
    return rows, cols, dict(grid)


def paper_for(row_runs: list[Run]) -> PaperCell | None:
    r = row_runs[0]
    return paper_cell(r.task, r.method, r.overrides, r.config.get("method_kwargs") or {})


def aggregates(rep: Report, reps: int, seed: int, reference: str | None,
               score: str = "success") -> dict[str, Any]:
    """Per column: mean / median / IQM of ``score`` with intervals; P(reference > column)."""
    rows, cols, grid = cells(rep)
    agg, poi = {}, {}
    groups = {c: {row: st["scores"] for row in rows
                  if (row, c) in grid and (st := cell_stats(grid[(row, c)], score))}
              for c in cols}
    groups = {c: g for c, g in groups.items() if g}
    cols = [c for c in cols if c in groups]
    for c in cols:
        iv = bootstrap_aggregates(list(groups[c].values()), reps=reps, seed=seed)
        agg[c] = {"tasks": len(groups[c]), "runs": sum(map(len, groups[c].values())),
                  **{k: v.as_list() for k, v in iv.items()}}
    if reference in groups:
        for c in cols:
            common = [row for row in groups[reference] if row in groups[c]]
            if c == reference or not common:
                continue
            iv = probability_of_improvement_interval(
                [groups[reference][t] for t in common], [groups[c][t] for t in common],
                reps=reps, seed=seed)
            poi[c] = {"tasks": len(common), "poi": iv.as_list()}
    return {"aggregates": agg, "poi": poi}


# ---------------------------------------------------------------------------------------------
# tables
# ---------------------------------------------------------------------------------------------
def _paper_row(keys: list[tuple[str, str]], grid: dict, tex: bool) -> tuple[str, list[str]] | None:
    found = [paper_for(grid[k]) if k in grid else None for k in keys]
    if not any(found):
        return None
    first = next(p for p in found if p)
    name = f"paper: {first.row}" + (" (proxy: another task)" if first.proxy else "")
    texts = [f"{p.value:.1f} ({p.table.split(' (')[0]} {p.column})" if p else dash(tex)
             for p in found]
    return esc(name, tex), texts


def flat_table(rep: Report, tex: bool, score: str = "success") -> list[str]:
    """Rows = tasks, columns = every column label; paper rows under the tasks (final success)."""
    rows, cols, grid = cells(rep)
    body = []
    for row in rows:
        keys = [(row, c) for c in cols]
        body.append([esc(row, tex), *row_cells(keys, grid, tex, score)])
        pr = _paper_row(keys, grid, tex) if score == "success" else None
        if pr:
            body.append([pr[0], *pr[1]])
    return render(["task", *(esc(c, tex) for c in cols)], body, tex)


def grid_tables(rep: Report, tex: bool) -> list[str]:
    """The grid as the paper's Table VI (one or two method-option axes of one method)."""
    rows, _, grid = cells(rep)
    gridded = [r for r in rep.runs if any(k in r.overrides for k in rep.axes)]
    methods = sorted({r.method for r in gridded})
    if not rep.axes or len(rep.axes) > 2 or len(methods) != 1 or rep.split:
        return []
    method = methods[0]
    label_of: dict[tuple, str] = {}
    vals: list[list[Any]] = [[] for _ in rep.axes]
    for r in gridded:
        point = tuple(r.overrides.get(k) for k in rep.axes)
        label_of[point] = r.label
        for i, v in enumerate(point):
            if v not in vals[i]:
                vals[i].append(v)
    for v in vals:
        v.sort(key=_order)
    out = []
    if len(rep.axes) == 1:
        keys_of = {row: [(row, label_of.get((v,), "")) for v in vals[0]] for row in rows}
        body = []
        for row in rows:
            body.append([esc(row, tex), *row_cells(keys_of[row], grid, tex)])
            pr = _paper_row(keys_of[row], grid, tex)
            if pr:
                body.append([pr[0], *pr[1]])
        head = [esc(f"{method}: {rep.axes[0]} =", tex), *(_fmt(v) for v in vals[0])]
        return render(head, body, tex)
    a, b = rep.axes
    for row in rows:
        keys = {va: [(row, label_of.get((va, vb), "")) for vb in vals[1]] for va in vals[0]}
        flat = [k for ks in keys.values() for k in ks if k in grid]
        if not flat:
            continue
        best = max(cell_stats(grid[k])["mean"] for k in flat)
        body = []
        for va in vals[0]:
            texts = []
            for k in keys[va]:
                if k not in grid:
                    texts.appenddash(tex)
                    continue
                s, p = cell_stats(grid[k]), paper_for(grid[k])
                t, n = cell_text(s, tex)
                t = (bold(t, tex) if math.isclose(s["mean"], best) else t) + n
                texts.append(t + (f" [paper {p.value:.1f}]" if p else ""))
            body.append([_fmt(va), *texts])
        head = [esc(f"{row}, {method}: {a} \\ {b} =", tex), *(_fmt(v) for v in vals[1])]
        out += render(head, body, tex)
    return out


SMALL_N = 5  # fewer runs per cell than this: the percentile bootstrap is too narrow


def small_n_note(grid: dict[tuple[str, str], list[Run]]) -> str | None:
    """A caution when some cell has fewer than ``SMALL_N`` runs, else None: a percentile
    bootstrap over n runs can only return values among those n (its interval is a range of
    resampled means), so with few seeds it understates the uncertainty and at n = 1 it has zero
    width (Agarwal et al., NeurIPS 2021, recommend more runs or reading the intervals as rough)."""
    if not grid:
        return None
    n = min(len(v) for v in grid.values())
    if n >= SMALL_N:
        return None
    return (f"**Caution: small samples.** The smallest cell has {n} run(s) (fewer than "
            f"{SMALL_N}): the bootstrap intervals resample only those runs, understate the "
            "uncertainty" + (" and have zero width where n = 1" if n == 1 else "")
            + "; read them as rough, and differences within them as not shown.")


def _ci(v: list[float]) -> str:
    return f"{pct(v[0])} [{pct(v[1])}, {pct(v[2])}]"


def stats_tables(stats: dict[str, Any], reference: str | None, tex: bool) -> list[str]:
    agg = stats["aggregates"]
    body = [[esc(c, tex), str(a["tasks"]), str(a["runs"]), _ci(a["mean"]), _ci(a["median"]),
             _ci(a["iqm"])] for c, a in agg.items()]
    head = ["method", "tasks", "runs", "mean [95% CI]", "median [95% CI]", "IQM [95% CI]"]
    out = render([esc(h, tex) for h in head], body, tex)
    if stats["poi"]:
        p = stats["poi"]
        body = [[esc(c, tex), str(v["tasks"]),
                 f"{v['poi'][0]:.2f} [{v['poi'][1]:.2f}, {v['poi'][2]:.2f}]"] for c, v in p.items()]
        head = [f"P({reference} > method)", "tasks", "estimate [95% CI]"]
        out += render([esc(h, tex) for h in head], body, tex)
    return out


# ---------------------------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------------------------
def _settings(rep: Report) -> list[str]:
    keys = ("preset", "total_steps", "eval_episodes", "eval_deterministic", "num_envs",
            "num_steps", "update_epochs", "frame_stack")
    out = []
    for k in keys:
        vals = sorted({_fmt(r.config.get(k)) for r in rep.runs})
        out.append(f"{k} {' / '.join(vals)}" + (" (a column setting)" if k in rep.split else ""))
    return out


def build(root: Path, out: Path, reps: int = DEFAULT_REPS, seed: int = 0,
          reference: str | None = "vitas", plots: bool = True,
          argv: list[str] | None = None) -> dict[str, Any]:
    """Read ``root``, write the report into ``out``; returns summary.json's content."""
    rep = collect(root, out)
    out.mkdir(parents=True, exist_ok=True)
    rows, cols, grid = cells(rep)
    stats = aggregates(rep, reps, seed, reference) if rep.runs else {"aggregates": {}, "poi": {}}
    speed = (aggregates(rep, reps, seed, reference, score="auc") if rep.runs
             else {"aggregates": {}, "poi": {}})
    ref = reference if reference in cols else None
    curves = plot_curves(rows, cols, grid, out) if plots and rep.runs else {}
    agg_fig = plot_aggregates(stats, out) if plots and rep.runs else []
    gt_md, gt_tex = grid_tables(rep, False), grid_tables(rep, True)
    cmd = " ".join(["vitas", "report", *(argv or [str(root)])])
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    md = [f"# Report: {root}", "",
          (f"`{cmd}` at {when}: {len(rep.runs)} runs in {len(rows)} task(s) x {len(cols)} "
           f"column(s), {len(rep.skipped)} run folder(s) skipped."), "",
          "Settings of the runs: " + "; ".join(_settings(rep)) + ".", ""]
    md += ["## Final success rate (%)", "",
           ("Cell: the final evaluation's success rate (eval.json) in percent, mean ± sample "
            "std (ddof=1) over seeds, (n) seeds; bold: the best mean of the row. `paper:` rows: "
            f"the paper's number for that row and column ({SOURCE}; the paper trains 3M steps "
            "with 5 seeds; a proxy row is another, harder task)."), ""]
    if gt_md:
        md += ["Grid (laid out as the paper's Table VI):", "", *gt_md, "Every cell:", ""]
    md += flat_table(rep, False)
    abl_md = ablation_table(rows, cols, grid, False)
    if abl_md:
        md += ["### Ablations (laid out as the paper's Table V)", "",
               ("The ablation columns beside plain ViTaS (V), under the paper's Table V codes; "
                "`paper:` rows: Table V's numbers (its V column is Table V's ViTaS run, not "
                "Table I's)."), "", *abl_md]
    poi_text = (f" Probability of improvement: P({ref} > method), ties counting half, averaged "
                "over the tasks both have; stratified independent bootstrap interval."
                if ref else f" No column {reference!r}: no probability of improvement.")
    md += ["## Across tasks and seeds (%)", "",
           ("Mean (of per-task means), median (of per-task means) and IQM (of all runs) of the "
            f"final success rate, 95% stratified bootstrap intervals (percentile, {reps} "
            f"replicates, seed {seed}; runs resampled within each task, as rliable).{poi_text}"),
           ""]
    caution = small_n_note(grid)
    md += [caution, ""] if caution else []
    md += stats_tables(stats, ref, False) if rep.runs else ["(no finished runs)", ""]
    thr = f"{100 * THRESHOLD:.0f}%"
    md += ["## Learning speed (%)", "",
           ("Where final success saturates, how fast a run got there still separates methods. "
            "Cell: the mean training success over the run in percent (the area under the "
            "training-success curve of metrics.jsonl divided by its step range), mean ± sample "
            f"std over seeds, (n) seeds, then each seed's first step at >= {thr} training "
            "success (`never`: not within the run); bold: the best mean of the row. The "
            "aggregates and P(improvement) below are of that mean training success."), ""]
    md += flat_table(rep, False, score="auc")
    abl_speed = ablation_table(rows, cols, grid, False, score="auc")
    md += ["Ablations (Table V columns):", "", *abl_speed] if abl_speed else []
    md += stats_tables(speed, ref, False) if speed["aggregates"] else ["(no curves)", ""]
    if curves or agg_fig:
        md += ["## Learning curves", "",
               ("Training success rate and episodic return (the last 32 training episodes, "
                "metrics.jsonl) against environment steps: the mean over seeds, shaded the "
                "min-max over seeds."), ""]
        md += [f"![{row}](curves/{p[0].name})" for row, p in curves.items()]
        md += ([f"![aggregates]({agg_fig[0].name})"] if agg_fig else []) + [""]
    if rep.runs:
        ordered = sorted(rep.runs, key=lambda r: (rows.index(r.row), cols.index(r.label), r.seed))
        md += ["## Runs", "",
               ("One row per run folder: the final evaluation (eval.json) with its Wilson 95% "
                "interval, the training success (metrics.jsonl, interpolated) at fractions of "
                f"the run's total_steps and its maximum, the first step at >= {thr} training "
                "success, the evaluated step."), "", *render(*run_rows(ordered, thr), False)]
    if rep.skipped:
        md += ["## Skipped run folders", ""]
        md += [f"- `{rel}`: {why}" for rel, why in rep.skipped] + [""]
    if rep.notes:
        md += ["## Notes", "", *(f"- {n}" for n in rep.notes), ""]
    tex = [f"% vitas report {root}: final success rate (%), mean $\\pm$ std over seeds (n)",
           *gt_tex, *flat_table(rep, True), *ablation_table(rows, cols, grid, True),
           *(stats_tables(stats, ref, True) if rep.runs else []),
           f"% learning speed: mean training success over the run (%), first step at >= {thr}",
           *flat_table(rep, True, score="auc"), *ablation_table(rows, cols, grid, True, "auc"),
           *(stats_tables(speed, ref, True) if speed["aggregates"] else [])]
    atomic_write_text(out / "table.md", "\n".join(md))
    atomic_write_text(out / "table.tex", "\n".join(tex))
    summary = {
        "root": str(root), "reference": ref,
        "bootstrap": {"reps": reps, "seed": seed, "size": 0.95,
                      "min_runs_per_cell": min((len(v) for v in grid.values()), default=0),
                      "small_n_caution": caution},
        "axes": rep.axes, "column_settings": rep.split,
        "ablation_columns": dict(ablation_columns(cols, grid)), "rows": rows, "columns": cols,
        "cells": {row: {c: {**cell_stats(grid[(row, c)]),
                            "paper": (p.__dict__ if (p := paper_for(grid[(row, c)])) else None)}
                        for c in cols if (row, c) in grid} for row in rows},
        **stats,
        "learning_speed": {
            "threshold": THRESHOLD,
            "cells": {row: {c: st for c in cols if (row, c) in grid
                            and (st := cell_stats(grid[(row, c)], "auc"))} for row in rows},
            **speed},
        "runs": [{"rel": r.rel, "task": r.task, "method": r.method, "seed": r.seed,
                  "row": r.row, "column": r.label, "success_rate": r.success,
                  "mean_return": r.mean_return, "step": r.step, "mean_training_success": r.auc,
                  "first_step_at_threshold": r.first_hit, **run_numbers(r)} for r in rep.runs],
        "skipped": [{"folder": f, "reason": w} for f, w in rep.skipped],
        "notes": rep.notes,
        "figures": [str(p) for ps in curves.values() for p in ps] + [str(p) for p in agg_fig],
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    return summary


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(
        prog="vitas report",
        description="Paper-style tables (Markdown, LaTeX), aggregate statistics (IQM, "
        "bootstrap intervals, probability of improvement) and learning curves of the run "
        "folders under DIR. docs/experiments.md has the guide.")
    p.add_argument("dir", help="a vitas sweep root or any folder of run folders")
    p.add_argument("--out", default=None, help="output folder (default DIR/report)")
    p.add_argument("--reference", default="vitas",
                   help="column whose probability of improvement over the others is reported")
    p.add_argument("--reps", type=int, default=DEFAULT_REPS, help="bootstrap replicates")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--no-plots", action="store_true", help="tables and statistics only")
    a = p.parse_args(argv)

    def body() -> int:
        root = Path(a.dir).expanduser().resolve()
        if not root.is_dir():
            raise FileNotFoundError(f"{a.dir!r} is not a folder")
        out = Path(a.out).expanduser().resolve() if a.out else root / "report"
        s = build(root, out, reps=a.reps, seed=a.seed, reference=a.reference,
                  plots=not a.no_plots, argv=argv)
        print(f"{len(s['runs'])} runs, {len(s['skipped'])} skipped -> {out / 'table.md'}, "
              f"{out / 'table.tex'}, {out / 'summary.json'}"
              + (f", {len(s['figures'])} figures" if s["figures"] else ""))
        for f in s["skipped"]:
            print(f"  skipped {f['folder']}: {f['reason']}", file=sys.stderr)
        return 0

    return run_command("vitas report", body)


if __name__ == "__main__":
    raise SystemExit(main())
