"""Table cells and layouts of ``vitas report``: a cell's statistics and text (Markdown or LaTeX),
a row with its best mean in bold, and the ablation table laid out as the paper's Table V.

A cell is the list of runs of one (row, column); a run is any object with the fields of
``vitas.experiments.report.Run`` that are read here (``task``, ``method``, ``overrides``,
``seed`` and the scores ``success`` / ``auc`` / ``first_hit``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from vitas.experiments.paper_results import (
    TABLE_V,
    TABLE_V_COLUMNS,
    TABLE_V_METHODS,
    paper_rows,
)
from vitas.experiments.stats import mean_std

Grid = dict[tuple[str, str], list[Any]]  # (row, column) -> the cell's runs, sorted by seed


def cell_stats(runs: Sequence[Any], score: str = "success") -> dict[str, Any] | None:
    """mean, sample std, n, seeds and scores of ``score`` (a run field) over the runs that have
    it; None when none has it."""
    runs = [r for r in runs if getattr(r, score) is not None]
    if not runs:
        return None
    mean, std = mean_std([getattr(r, score) for r in runs])
    return {"mean": mean, "std": std, "n": len(runs), "seeds": [r.seed for r in runs],
            "scores": [getattr(r, score) for r in runs]}


def pct(x: float) -> str:
    return f"{100 * x:.1f}"


def cell_text(st: dict[str, Any], tex: bool) -> tuple[str, str]:
    """(``mean ± std`` in percent, `` (n)``)."""
    pm = r" $\pm$ " if tex else " ± "
    body = pct(st["mean"]) + (pm + pct(st["std"]) if st["std"] is not None else "")
    return body, f" ({st['n']})"


def bold(text: str, tex: bool) -> str:
    return (r"\textbf{" + text + "}") if tex else f"**{text}**"


def dash(tex: bool) -> str:
    return "--" if tex else "–"


_TEX = str.maketrans({"\\": r"\textbackslash{}", "_": r"\_", "&": r"\&", "%": r"\%",
                      "#": r"\#", "$": r"\$", "{": r"\{", "}": r"\}", "<": "$<$", ">": "$>$",
                      "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"})


def esc(s: str, tex: bool) -> str:
    """``s`` safe inside a LaTeX or Markdown table cell."""
    return s.translate(_TEX) if tex else s.replace("|", "\\|")


def hits(runs: Sequence[Any]) -> str:
    """Each run's first step at the learning-speed threshold (``33k / never``)."""
    return " / ".join(f"{r.first_hit / 1000:.0f}k" if r.first_hit is not None else "never"
                      for r in runs if r.auc is not None)


def row_cells(keys: list[tuple[str, str]], grid: Grid, tex: bool,
              score: str = "success") -> list[str]:
    """Cell texts of one table row (``keys`` = (row, column) per cell), the best mean bold; with
    ``score="auc"`` each cell also lists its runs' first steps at the threshold."""
    stats = [cell_stats(grid[k], score) if k in grid else None for k in keys]
    best = max((s["mean"] for s in stats if s), default=None)
    out = []
    for k, s in zip(keys, stats):
        if s is None:
            out.append(dash(tex))
            continue
        body, n = cell_text(s, tex)
        out.append((bold(body, tex) if math.isclose(s["mean"], best) else body) + n
                   + (f"; {hits(grid[k])}" if score == "auc" else ""))
    return out


def render(header: list[str], body: list[list[str]], tex: bool) -> list[str]:
    """A Markdown or booktabs table, then an empty line."""
    if tex:
        lines = [r"\begin{tabular}{l" + "c" * (len(header) - 1) + "}", r"\toprule",
                 " & ".join(header) + r" \\", r"\midrule"]
        lines += [" & ".join(r) + r" \\" for r in body]
        return [*lines, r"\bottomrule", r"\end{tabular}", ""]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    return lines + ["| " + " | ".join(r) + " |" for r in body] + [""]


# ---------------------------------------------------------------------------------------------
# the ablation table (paper Table V)
# ---------------------------------------------------------------------------------------------
def ablation_columns(cols: list[str], grid: Grid) -> list[tuple[str, str]]:
    """(Table V column, our column label) for every Table V column the report has, in the
    paper's order; empty unless plain ``vitas`` (V) and at least one ablation are present, or
    when a Table V column matches more than one of our columns (runs split by a setting)."""
    found: dict[str, list[str]] = {}
    for c in cols:
        runs = [r for k, rs in grid.items() if k[1] == c for r in rs]
        if not runs:
            continue
        r = runs[0]
        for code in TABLE_V_COLUMNS:
            method, opts = TABLE_V_METHODS[code]
            if r.method == method and dict(r.overrides) == opts:
                found.setdefault(code, []).append(c)
    if "V" not in found or len(found) < 2 or any(len(v) > 1 for v in found.values()):
        return []
    return [(code, found[code][0]) for code in TABLE_V_COLUMNS if code in found]


def ablation_table(rows: list[str], cols: list[str], grid: Grid, tex: bool,
                   score: str = "success") -> list[str]:
    """Rows = tasks, columns = the Table V columns present (``V`` is plain ViTaS); under each
    task that has a Table V row (itself or its proxy), the paper's numbers (final success only:
    the paper reports no learning speed); [] when the report has no ablation
    (``ablation_columns``)."""
    abl = ablation_columns(cols, grid)
    if not abl:
        return []
    body = []
    for row in rows:
        keys = [(row, c) for _, c in abl]
        if not any(k in grid for k in keys):
            continue
        body.append([esc(row, tex), *row_cells(keys, grid, tex, score)])
        task = next(r.task for k in keys if k in grid for r in grid[k])
        names, proxy = paper_rows(task)
        for name in (n for n in names if n in TABLE_V and score == "success"):
            label = f"paper: {name}" + (" (proxy: another task)" if proxy else "")
            vals = [f"{TABLE_V[name][TABLE_V_COLUMNS.index(code)]:.1f}" for code, _ in abl]
            body.append([esc(label, tex), *vals])
    head = ["task", *(esc(f"{code} ({c})", tex) for code, c in abl)]
    return render(head, body, tex) if body else []
