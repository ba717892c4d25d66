"""Run folders: config.json, metrics.jsonl, TensorBoard events, checkpoints/, curve.png.

Generic (used by the PPO trainer and the Diffusion-Policy trainer). Layout of one run::

  <run>/config.json          the full training config (written once, at creation)
  <run>/metrics.jsonl        one JSON object per update/log event, each with an integer "step"
  <run>/tb/                  TensorBoard event files (same scalars as metrics.jsonl)
  <run>/checkpoints/         step_<N>.safetensors + step_<N>.json (see vitas.checkpoint)
  <run>/curve.png            the curves of metrics.jsonl against "step"

Resuming from a checkpoint at step S calls ``MetricsLog.truncate_after(S)`` (records written
after the checkpoint by the killed process are dropped, so re-running those steps does not
duplicate them) and opens TensorBoard with ``purge_step=S + 1`` for the same reason.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from vitas.checkpoint import _json_default, atomic_write_text


def default_run_dir(root: str | Path, task: str, method: str, seed: int) -> Path:
    """``root/<task>__<method>__s<seed>__<UTC time>`` (named by task, method, seed and time)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    return Path(root) / f"{task}__{method}__s{seed}__{stamp}"


class MetricsLog:
    """Append-only JSON-lines file; one dict per line, each with an integer ``step``."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def append(self, record: dict[str, Any]) -> None:
        """Append one record (flushed at once; a killed process loses at most a partial line)."""
        if "step" not in record:
            raise ValueError(f"metrics record needs a 'step' field, got keys {sorted(record)}")
        line = json.dumps(_finite_or_none(record), default=_json_default, allow_nan=False)
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(line + "\n")
            f.flush()

    def read(self) -> list[dict[str, Any]]:
        """All complete records (a partial last line from a killed writer is skipped)."""
        if not self.path.is_file():
            return []
        out = []
        for line in self.path.read_text("utf-8").splitlines():
            line = line.strip()
            if not line:
                continue
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return out

    def truncate_after(self, step: int) -> int:
        """Keep only records with ``step <= step`` (atomic rewrite); returns the number dropped."""
        recs = self.read()
        keep = [r for r in recs if int(r.get("step", 0)) <= step]
        text = "".join(json.dumps(r, default=_json_default) + "\n" for r in keep)
        atomic_write_text(self.path, text)
        return len(recs) - len(keep)


def _finite_or_none(record: dict[str, Any]) -> dict[str, Any]:
    """Non-finite floats become null (JSON has no NaN); the rest is unchanged."""
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in record.items()
    }


class RunFolder:
    """A training run's folder. ``create`` for a new run, ``open`` to resume or evaluate one."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    @classmethod
    def create(cls, path: str | Path, config: dict[str, Any]) -> RunFolder:
        """Make a new run folder holding ``config.json``.

        Refuses (ValueError) a folder that exists and is not empty, so an old run is never
        overwritten by accident: resume it instead, or pick another folder.
        """
        p = Path(path)
        if p.exists() and (not p.is_dir() or any(p.iterdir())):
            raise ValueError(
                f"run_dir={str(p)!r} exists and is not empty; resume it with "
                f"`--resume {p}` or choose another --run-dir"
            )
        p.mkdir(parents=True, exist_ok=True)
        run = cls(p)
        run.checkpoints_dir.mkdir(exist_ok=True)
        atomic_write_text(run.config_path, json.dumps(config, indent=2, default=_json_default))
        return run

    @classmethod
    def open(cls, path: str | Path) -> RunFolder:
        """An existing run folder (ValueError when it has no config.json)."""
        run = cls(path)
        if not run.config_path.is_file():
            raise ValueError(f"{str(run.path)!r} is not a run folder (no config.json in it)")
        return run

    @property
    def config_path(self) -> Path:
        return self.path / "config.json"

    @property
    def checkpoints_dir(self) -> Path:
        return self.path / "checkpoints"

    @property
    def curve_path(self) -> Path:
        return self.path / "curve.png"

    @property
    def metrics(self) -> MetricsLog:
        return MetricsLog(self.path / "metrics.jsonl")

    def read_config(self) -> dict[str, Any]:
        try:
            return json.loads(self.config_path.read_text("utf-8"))
        except json.JSONDecodeError as e:
            raise ValueError(f"{self.config_path} is corrupt: {e}") from e

    def tensorboard(self, purge_step: int | None = None):
        """A ``torch.utils.tensorboard.SummaryWriter`` on ``<run>/tb`` (None if unavailable)."""
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard not installed: metrics.jsonl still has everything
            return None
        return SummaryWriter(log_dir=str(self.path / "tb"), purge_step=purge_step)


def log_scalars(writer: Any, record: dict[str, Any], step: int) -> None:
    """Every finite numeric entry of ``record`` (except ``step``) to a SummaryWriter."""
    if writer is None:
        return
    for k, v in record.items():
        if k == "step" or isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        if math.isfinite(v):
            writer.add_scalar(k, v, step)


def plot_curve(
    metrics_path: str | Path,
    out_png: str | Path,
    panels: Iterable[tuple[str, str]] = (
        ("charts/success_rate", "success rate"),
        ("charts/episodic_return", "episodic return"),
    ),
    title: str = "",
) -> Path:
    """Plot the given metrics of a metrics.jsonl against ``step`` into a PNG; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    recs = MetricsLog(metrics_path).read()
    panels = list(panels)
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.6), squeeze=False)
    for ax, (key, label) in zip(axes[0], panels):
        pts = [(r["step"], r[key]) for r in recs if isinstance(r.get(key), (int, float))]
        if pts:
            xs, ys = zip(*pts)
            ax.plot(xs, ys, marker="." if len(pts) < 50 else None)
        ax.set_xlabel("environment steps")
        ax.xaxis.set_major_formatter(matplotlib.ticker.EngFormatter(sep=""))  # 100k, not 100000
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if key.endswith("success_rate"):
            ax.set_ylim(-0.02, 1.02)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out_png)
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(out)
    return out
