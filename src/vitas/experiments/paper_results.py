"""The paper's reported success rates (percent) as data, each cited by table, row and column.

Source: shared/paper/vitas_paper.tex (ViTaS), the tables in the order they appear:

* Table I "Performance" (RL, PPO, 3M steps, 5 seeds): ``TABLE_I``;
* Table III "Generalization ability" (Pen Rotate with a fixed / random target): ``TABLE_III``;
* Table V "Ablation study" (5 seeds): ``TABLE_V``;
* Table VI "Ablation on lambda, mu in learning objective": ``TABLE_VI_MU`` (mu varied, lambda = 1)
  and ``TABLE_VI_LAMBDA`` (lambda varied, mu = 0.1).

(Table II is imitation learning and Table IV the real robot; neither has a PPO row here.)

Paper task names map to vitas task names in ``PAPER_TASKS`` (None: vitas has no such task);
paper columns map to a vitas method plus the method options that make it (``TABLE_I_METHODS``,
``TABLE_V_METHODS``, Table VI's ``lam`` / ``mu``). ``paper_cell`` finds the paper's number for one
of our (task, method, options) cells. ``PROXY_TASKS`` names the paper row shown beside a vitas
task that is not in the paper (``insertion-easy`` -> Insertion, the harder task that vitas's
``insertion`` implements); a report marks such numbers as a proxy.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

SOURCE = "shared/paper/vitas_paper.tex"

# paper row name -> vitas task (None: not implemented in vitas)
PAPER_TASKS: dict[str, str | None] = {
    "Insertion": "insertion",
    "Door": "door",
    "Lift": "lift",
    "Pen Rotate": "pen-rotate",
    "Dual Arm Lift": "dual-arm-lift",
    "Mobile Catch": None,
    "Egg Rotate": "egg-rotate",
    "Block Rotate": "block-rotate",
    "Block Spin": None,
    "Insertion Noisy": "insertion-noisy",
    "Lift w/ Cap": "lift-cap",
    "Lift w/ Can": "lift-can",
    # Table III
    "Pen Rotate w/ Fixed Target": "pen-rotate",
    "Pen Rotate w/ Random Target": "pen-rotate-random",
}

# vitas task not in the paper -> the vitas task whose paper row is shown beside it, as a proxy
PROXY_TASKS: dict[str, str] = {"insertion-easy": "insertion"}

# --- Table I: Performance (each experiment repeats 5 times) ---------------------------------
TABLE_I_COLUMNS = ("ViTaS", "MVT", "CVT", "M3L", "PoE", "VTT", "Concat")
TABLE_I_METHODS: dict[str, str] = {
    "ViTaS": "vitas", "MVT": "mvitac", "CVT": "convitac", "M3L": "m3l", "PoE": "poe",
    "VTT": "vtt", "Concat": "concat",
}
TABLE_I: dict[str, tuple[float, ...]] = {
    #                  ViTaS   MVT    CVT    M3L   PoE   VTT   Concat
    "Insertion":       (98.2, 64.3, 83.9, 72.1, 11.4, 78.6, 19.3),
    "Door":            (100.0, 100.0, 100.0, 100.0, 98.2, 99.8, 100.0),
    "Lift":            (97.5, 97.9, 70.2, 20.6, 71.9, 70.4, 76.7),
    "Pen Rotate":      (99.2, 77.1, 79.6, 73.1, 0.3, 0.7, 2.9),
    "Dual Arm Lift":   (100.0, 87.5, 90.8, 88.2, 92.6, 77.1, 76.8),
    "Mobile Catch":    (64.9, 44.2, 64.2, 15.8, 0.4, 53.3, 0.6),
    "Egg Rotate":      (85.7, 71.6, 58.1, 4.2, 0.9, 0.5, 0.7),
    "Block Rotate":    (93.3, 69.1, 70.4, 11.6, 0.8, 1.3, 4.4),
    "Block Spin":      (70.5, 35.7, 43.4, 30.8, 20.6, 0.9, 15.7),
    "Insertion Noisy": (89.2, 51.6, 70.5, 47.3, 20.7, 63.4, 26.9),
    "Lift w/ Cap":     (99.6, 67.8, 49.9, 54.2, 58.1, 54.7, 87.5),
    "Lift w/ Can":     (97.8, 76.7, 55.9, 41.3, 52.6, 69.4, 75.8),
    "Average":         (91.4, 70.3, 71.5, 46.6, 35.7, 47.5, 40.6),
}

# --- Table III: Generalization ability ----------------------------------------------------
TABLE_III_COLUMNS = ("ViTaS", "MVT", "CVT", "M3L")
TABLE_III: dict[str, tuple[float, ...]] = {
    "Pen Rotate w/ Fixed Target":  (99.2, 77.1, 79.6, 73.1),
    "Pen Rotate w/ Random Target": (78.4, 47.5, 51.3, 42.7),
}

# --- Table V: Ablation study (each experiment repeats 5 times) ------------------------------
TABLE_V_COLUMNS = ("V", "TA", "U", "S", "C", "TC", "K1", "K20", "K50")
# column -> (vitas method, the method options that make it); K10 is ViTaS's default
TABLE_V_METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "V": ("vitas", {}),
    "TA": ("vitas-no-tactile", {}),
    "U": ("vitas-unified", {}),
    "S": ("vitas-no-contrastive", {}),
    "C": ("vitas-no-cvae", {}),
    "TC": ("vitas-time-contrastive", {}),
    "K1": ("vitas", {"k": 1}),
    "K20": ("vitas", {"k": 20}),
    "K50": ("vitas", {"k": 50}),
}
TABLE_V: dict[str, tuple[float, ...]] = {
    #               V     TA    U     S     C     TC    K1    K20   K50
    "Insertion":    (99.2, 88.1, 61.6, 90.3, 71.1, 75.2, 83.3, 85.1, 78.7),
    "Block Rotate": (92.7, 67.7, 18.4, 67.7, 70.2, 79.5, 88.0, 77.9, 70.1),
    "Egg Rotate":   (85.3, 24.3, 3.3, 6.5, 48.4, 57.7, 65.2, 41.2, 3.6),
    "Average":      (92.5, 60.9, 27.1, 54.7, 63.2, 70.6, 78.8, 68.1, 67.3),
}

# --- Table VI: Ablation on lambda, mu (the first column of each block is ViTaS) --------------
TABLE_VI_MU_VALUES = (0.1, 0.01, 1.0, 10.0, 0.5, 0.05)  # mu, with lambda = 1
TABLE_VI_MU: dict[str, tuple[float, ...]] = {
    "Egg Rotate":   (85.7, 42.5, 67.7, 58.4, 68.6, 77.8),
    "Block Rotate": (93.3, 60.3, 74.1, 48.9, 80.2, 76.5),
}
TABLE_VI_LAMBDA_VALUES = (1.0, 0.1, 10.0, 100.0, 5.0, 0.5)  # lambda, with mu = 0.1
TABLE_VI_LAMBDA: dict[str, tuple[float, ...]] = {
    "Egg Rotate":   (85.7, 57.9, 55.2, 41.3, 69.1, 78.8),
    "Block Rotate": (93.3, 74.0, 66.9, 43.2, 79.8, 85.1),
}


@dataclass(frozen=True)
class PaperCell:
    """One number of the paper: ``value`` (success rate, percent) at ``table`` / ``row`` /
    ``column``; ``proxy`` when it is shown beside a different (vitas-only) task."""

    value: float
    table: str
    row: str
    column: str
    proxy: bool = False

    def cite(self) -> str:
        extra = ", proxy row" if self.proxy else ""
        return f"paper {self.table}, row {self.row!r}, column {self.column!r}{extra}"


def paper_rows(task: str) -> tuple[list[str], bool]:
    """The paper row names of vitas task ``task`` and whether they are a proxy."""
    rows = [r for r, t in PAPER_TASKS.items() if t == task]
    if rows:
        return rows, False
    proxy = PROXY_TASKS.get(task)
    return ([r for r, t in PAPER_TASKS.items() if t == proxy] if proxy else []), bool(proxy)


def _close(a: Any, b: float) -> bool:
    return isinstance(a, (int, float)) and not isinstance(a, bool) and abs(float(a) - b) < 1e-9


def paper_cell(
    task: str,
    method: str,
    overrides: Mapping[str, Any] | None = None,
    resolved: Mapping[str, Any] | None = None,
) -> PaperCell | None:
    """The paper's number for our cell, or None.

    ``overrides`` are the run's explicit method options (config.json ``method_options``),
    ``resolved`` its full method options (``method_kwargs``: preset + overrides). Matching, in
    order: Table I (no overrides, a Table I method), Table III (same), Table V (an ablation
    method without overrides, or ``vitas`` with only ``k`` in {1, 20, 50}), Table VI (``vitas``
    with only ``lam`` / ``mu`` overridden, and resolved (lam, mu) = (1, mu) or (lambda, 0.1)).
    """
    ov = dict(overrides or {})
    res = {**dict(resolved or {}), **ov}
    rows, proxy = paper_rows(task)
    for row in rows:
        if not ov:
            for table, cols, data in (("Table I", TABLE_I_COLUMNS, TABLE_I),
                                      ("Table III", TABLE_III_COLUMNS, TABLE_III)):
                for i, col in enumerate(cols):
                    if row in data and TABLE_I_METHODS.get(col) == method:
                        return PaperCell(data[row][i], table, row, col, proxy)
        for i, col in enumerate(TABLE_V_COLUMNS):
            m, opts = TABLE_V_METHODS[col]
            if row in TABLE_V and m == method and ov == opts and col != "V":
                return PaperCell(TABLE_V[row][i], "Table V", row, col, proxy)
        if method == "vitas" and ov and set(ov) <= {"lam", "mu"}:
            lam, mu = res.get("lam"), res.get("mu")
            if row in TABLE_VI_MU and _close(lam, 1.0) and _close(mu, 0.1):  # both blocks' ViTaS
                return PaperCell(TABLE_VI_MU[row][0], "Table VI", row, "lambda=1 mu=0.1", proxy)
            if row in TABLE_VI_MU and _close(lam, 1.0):
                for i, v in enumerate(TABLE_VI_MU_VALUES):
                    if _close(mu, v):
                        return PaperCell(TABLE_VI_MU[row][i], "Table VI (mu, lambda=1)", row,
                                         f"mu={v:g}", proxy)
            if row in TABLE_VI_LAMBDA and _close(mu, 0.1):
                for i, v in enumerate(TABLE_VI_LAMBDA_VALUES):
                    if _close(lam, v):
                        return PaperCell(TABLE_VI_LAMBDA[row][i], "Table VI (lambda, mu=0.1)",
                                         row, f"lambda={v:g}", proxy)
    return None
