"""The report's per-run table: one row per run folder, the numbers a results page quotes.

For each run: the final evaluation as ``successes/episodes = rate (Wilson 95% interval)``
(eval.json; the interval computed here from the counts, ``vitas.stats.wilson_interval``), the
training success (metrics.jsonl's ``charts/success_rate``, linearly interpolated) at fixed
fractions of the run's ``total_steps`` and its maximum, the first step at the learning-speed
threshold, and the evaluated step. Kept out of ``report.py`` so that the report stays a layout of
tables; the numbers are plain functions of a run, tested in tests/experiments/test_report.py.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vitas.experiments.figures import SUCCESS, series
from vitas.stats import wilson_interval

FRACTIONS = (0.2, 0.4, 0.6)  # of total_steps: 20k / 40k / 60k of a 100k-step run


def run_numbers(run: Any) -> dict[str, Any]:
    """The per-run numbers (JSON-ready): ``successes`` / ``episodes`` / ``wilson95`` when
    eval.json has the counts, ``training_success_at`` {fraction: value or None} (None past the
    curve's end or without a curve), ``max_training_success`` (None without a curve)."""
    out: dict[str, Any] = {}
    ev = run.evaluation
    k, n = ev.get("successes"), ev.get("episodes")
    if isinstance(k, int) and isinstance(n, int) and 0 <= k <= n and n > 0:
        out.update(successes=k, episodes=n, wilson95=list(wilson_interval(k, n)))
    ser = series(run, SUCCESS)
    total = run.config.get("total_steps")
    at: dict[str, float | None] = {}
    for f in FRACTIONS:
        step = f * total if isinstance(total, (int, float)) else None
        ok = ser is not None and step is not None and ser[0][0] <= step <= ser[0][-1]
        at[f"{f:g}"] = float(np.interp(step, *ser)) if ok else None
    out["training_success_at"] = at
    out["max_training_success"] = float(ser[1].max()) if ser is not None else None
    return out


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.0f}%"


def run_rows(runs: list[Any], threshold: str = "threshold") -> tuple[list[str], list[list[str]]]:
    """(header, body) of the per-run table, runs in the order given; ``threshold`` names the
    learning-speed threshold in the header ("80%")."""
    fr = " / ".join(f"{f:g}" for f in FRACTIONS)
    head = ["run", "final eval (Wilson 95%)",
            f"training success at {fr} of total_steps (max)", f"first step at >= {threshold}", "step"]
    body = []
    for r in runs:
        num = run_numbers(r)
        if "successes" in num:
            lo, hi = num["wilson95"]
            final = (f"{num['successes']}/{num['episodes']} = {100 * r.success:.0f}% "
                     f"({100 * lo:.0f}-{100 * hi:.0f}%)")
        else:
            final = f"{100 * r.success:.0f}%"
        curve = " / ".join(_pct(v) for v in num["training_success_at"].values())
        if num["max_training_success"] is not None:
            curve += f" ({_pct(num['max_training_success'])})"
        hit = "never" if r.first_hit is None and r.metrics else (
            "–" if r.first_hit is None else f"{r.first_hit:,}")
        body.append([f"{r.label}, seed {r.seed} ({r.row})", final, curve, hit,
                     "–" if r.step is None else f"{r.step:,}"])
    return head, body
