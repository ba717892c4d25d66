"""The report's figures (``vitas report``): learning curves per task and the aggregates' intervals.

Plain functions over the report's cells: ``grid`` maps (row, column) to that cell's runs, each with
``metrics`` (the records of metrics.jsonl, a list of dicts with ``step`` and the curve keys).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

SUCCESS, RETURN, STEP = "charts/success_rate", "charts/episodic_return", "step"


def series(run: Any, key: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(steps, values) of ``key`` in a run's metrics records (finite values only), or None."""
    pts = [(r[STEP], r[key]) for r in run.metrics or []
           if isinstance(r.get(key), (int, float)) and math.isfinite(r[key])]
    if not pts:
        return None
    xs, ys = np.asarray(pts, dtype=np.float64).T
    return xs, ys


def mean_band(runs: list[Any], key: str) -> tuple[np.ndarray, ...] | None:
    """(steps, mean, min, max) over the runs' curves of ``key``, on the steps of the longest
    curve within the range every run covers (each run interpolated linearly)."""
    ser = [s for s in (series(r, key) for r in runs) if s is not None]
    if not ser:
        return None
    lo, hi = max(s[0][0] for s in ser), min(s[0][-1] for s in ser)
    base = max(ser, key=lambda s: len(s[0]))[0]
    xs = base[(base >= lo) & (base <= hi)]
    if xs.size == 0:
        return None
    ys = np.stack([np.interp(xs, x, y) for x, y in ser])
    return xs, ys.mean(axis=0), ys.min(axis=0), ys.max(axis=0)


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, base: Path) -> list[Path]:
    base.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for ext in ("png", "svg"):
        p = base.with_suffix(f".{ext}")
        fig.savefig(p, dpi=120 if ext == "png" else None, bbox_inches="tight")
        out.append(p)
    _plt().close(fig)
    return out


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in s)


def plot_curves(rows: list[str], cols: list[str], grid: dict[tuple[str, str], list[Any]],
                out: Path) -> dict[str, list[Path]]:
    """One figure per task (row): training success and return vs steps, one line per column."""
    import matplotlib.ticker

    plt = _plt()
    colors = plt.get_cmap("tab10" if len(cols) <= 10 else "tab20").colors
    files = {}
    for row in rows:
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
        drawn = False
        for i, c in enumerate(cols):
            runs = [r for r in grid.get((row, c), []) if r.metrics]
            for ax, key in zip(axes, (SUCCESS, RETURN)):
                mb = mean_band(runs, key)
                if mb is None:
                    continue
                xs, m, lo, hi = mb
                col = colors[i % len(colors)]
                ax.plot(xs, m, color=col, lw=1.6, label=f"{c} (n={len(runs)})")
                ax.fill_between(xs, lo, hi, color=col, alpha=0.18, lw=0)
                drawn = True
        if not drawn:
            plt.close(fig)
            continue
        for ax, name in zip(axes, ("training success rate", "training episodic return")):
            ax.set_xlabel("environment steps")
            ax.xaxis.set_major_formatter(matplotlib.ticker.EngFormatter(sep=""))
            ax.set_ylabel(name)
            ax.grid(alpha=0.3)
        axes[0].set_ylim(-0.02, 1.02)
        fig.suptitle(f"{row}: mean over seeds, shaded min-max over seeds "
                     "(training episodes, last 32)", fontsize=10)
        fig.tight_layout()
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 0.0),
                   ncol=min(3, len(labels)), frameon=False)
        files[row] = _save(fig, out / "curves" / _slug(row))
    return files


def plot_aggregates(stats: dict[str, Any], out: Path) -> list[Path]:
    """Mean, median and IQM of final success per column with their 95% intervals."""
    agg = stats["aggregates"]
    if not agg:
        return []
    plt = _plt()
    names = list(agg)
    fig, axes = plt.subplots(1, 3, figsize=(11, 0.45 * len(names) + 1.4), sharey=True)
    y = np.arange(len(names))
    for ax, key in zip(axes, ("mean", "median", "iqm")):
        v = np.asarray([agg[n][key] for n in names]) * 100
        ax.hlines(y, v[:, 1], v[:, 2], lw=6, alpha=0.45, color="tab:blue")
        ax.plot(v[:, 0], y, "k|", ms=14, mew=2)
        ax.set_title(key.upper() if key == "iqm" else key)
        ax.set_xlim(-2, 102)
        ax.set_xlabel("final success rate (%)")
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(y, names)
    axes[0].invert_yaxis()
    fig.suptitle("across tasks and seeds: point estimate, 95% stratified bootstrap interval",
                 fontsize=10)
    fig.tight_layout()
    return _save(fig, out / "aggregate")
