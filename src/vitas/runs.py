"""Run folders: config.json, metrics.jsonl, TensorBoard events, checkpoints/, curve.png.

Generic (used by the PPO trainer and the Diffusion-Policy trainer). Layout of one run::

  <run>/config.json          the full training config (written at creation; the PPO trainer adds
                             ``task_options``, every task option, defaults included)
  <run>/metrics.jsonl        one JSON object per update/log event, each with an integer "step"
  <run>/tb/                  TensorBoard event files (same scalars as metrics.jsonl)
  <run>/checkpoints/         step_<N>.safetensors + step_<N>.json (see vitas.checkpoint)
  <run>/curve.png            the curves of metrics.jsonl against "step"
  <run>/provenance.json      per session (created / resumed): vitas version, git commit in a
                             checkout, library versions, UTC time (``vitas.provenance``)

Resuming from a checkpoint at step S calls ``MetricsLog.truncate_after(S)`` (records written
after the checkpoint by the killed process are dropped, so re-running those steps does not
duplicate them) and opens TensorBoard with ``purge_step=S + 1`` for the same reason.

``TrainingRun`` is that lifecycle written once for every trainer (create or resume the folder,
save + prune checkpoints, load the newest valid one, truncate metrics, TensorBoard purge,
interrupt and non-finite-loss handling); its docstring lists the whole interface.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from torch import Tensor

from vitas.checkpoint import (
    CheckpointError,
    _json_default,
    atomic_write_text,
    checkpoint_name,
    list_checkpoints,
    load_checkpoint,
    prune_checkpoints,
    save_checkpoint,
)
from vitas.config import NonFiniteLoss
from vitas.provenance import provenance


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
        run.record_provenance("created")
        return run

    @property
    def provenance_path(self) -> Path:
        return self.path / "provenance.json"

    def record_provenance(self, event: str) -> dict[str, Any]:
        """Append what is running now (vitas version, git commit in a checkout, library versions,
        UTC time) to ``provenance.json`` under ``event`` ("created" or "resumed"): the run folder
        says which code made each of its sessions."""
        path = self.provenance_path
        try:
            log = json.loads(path.read_text()) if path.is_file() else {"sessions": []}
            sessions = list(log.get("sessions", []))
        except (OSError, ValueError):
            sessions = []  # a damaged record is replaced, never a reason to stop training
        entry = {"event": event, "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                 **provenance()}
        sessions.append(entry)
        atomic_write_text(path, json.dumps({"sessions": sessions}, indent=2))
        return entry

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


class TrainingRun:
    """The lifecycle of one training run, written once for every trainer.

    The PPO trainer (``vitas.rl.train``) uses it; the Diffusion Policy trainer can adopt it as
    it is (a trainer only has to turn its state into ``(tensors, meta)`` and back). Interface::

        run = TrainingRun.create(path, config, kind="ppo", keep=4, keep_first=True,
                                 resume_command="vitas train --resume")   # a new run
        run = TrainingRun.open(path, kind="ppo", keep=4, keep_first=True,
                               resume_command="vitas train --resume")     # an existing run
        step = run.resume(load)       # newest valid checkpoint -> load(tensors, meta) -> its step
        with run.session():           # TensorBoard open (purging events after the resumed step)
            run.log(record)           #   metrics.jsonl + TensorBoard, at record["step"]
            base = run.save(step, tensors, meta)   # atomic step_<step> checkpoint, then prune
        run.update_config(total_steps=N)           # rewrite fields of config.json

    * ``create`` refuses a folder that exists and is not empty (ValueError); ``open`` needs a
      ``config.json`` in it (ValueError).
    * ``resume(load)`` tries the checkpoints newest first and takes the first whose files are
      intact (a corrupt or half-written one is skipped with a note on stderr; none at all is a
      CheckpointError). ``load(tensors, meta)`` restores the trainer and returns the step the
      checkpoint was taken at; a CheckpointError it raises (e.g. another method) is reported with
      the checkpoint's path. Then every metrics record after that step is dropped (returned by
      ``dropped``) and the TensorBoard writer of ``session()`` purges events after it, so steps
      run again after a kill are not logged twice.
    * ``save(step, tensors, meta)`` writes ``checkpoints/step_<step>`` atomically (see
      ``vitas.checkpoint``) and keeps the newest ``keep`` checkpoints, plus step 0's when
      ``keep_first``; returns the checkpoint's base path (also ``last_checkpoint``).
    * ``session()`` closes TensorBoard however the block ends. A ``vitas.config.NonFiniteLoss``
      raised in it comes out as a NonFiniteLoss whose message adds the last good checkpoint and
      the resume command; on KeyboardInterrupt the same two are printed to stderr and the
      interrupt goes on (``vitas.config.run_command`` turns it into exit code 130).
    """

    def __init__(
        self,
        folder: RunFolder,
        kind: str,
        keep: int,
        keep_first: bool = False,
        resume_command: str = "",
    ) -> None:
        _check_keep(keep)
        self.folder, self.kind, self.keep, self.keep_first = folder, kind, keep, keep_first
        self.resume_command = resume_command
        self.last_checkpoint: Path | None = None
        self.resumed_step: int | None = None
        self.dropped = 0
        self.writer: Any = None

    @classmethod
    def create(cls, path: str | Path, config: dict[str, Any], **kw: Any) -> TrainingRun:
        """A new run in ``path`` (must not exist or be empty) holding ``config.json``."""
        _check_keep(kw.get("keep"))  # before anything is written
        return cls(RunFolder.create(path, config), **kw)

    @classmethod
    def open(cls, path: str | Path, **kw: Any) -> TrainingRun:
        """An existing run folder (ValueError when it has no config.json)."""
        return cls(RunFolder.open(path), **kw)

    @property
    def path(self) -> Path:
        return self.folder.path

    @property
    def checkpoints_dir(self) -> Path:
        return self.folder.checkpoints_dir

    @property
    def metrics(self) -> MetricsLog:
        return self.folder.metrics

    def read_config(self) -> dict[str, Any]:
        return self.folder.read_config()

    def update_config(self, **changes: Any) -> None:
        """Rewrite ``config.json`` with ``changes`` applied (atomic); no-op when nothing changes."""
        saved = self.folder.read_config()
        new = {**saved, **changes}
        if new != saved:
            atomic_write_text(
                self.folder.config_path, json.dumps(new, indent=2, default=_json_default)
            )

    # --- checkpoints -----------------------------------------------------------------------
    def save(self, step: int, tensors: dict[str, Tensor], meta: dict[str, Any]) -> Path:
        """Checkpoint ``step_<step>`` (atomic), then prune; returns its base path."""
        folder = self.checkpoints_dir
        base = checkpoint_name(folder, step)
        save_checkpoint(base, tensors, meta, kind=self.kind)
        first = checkpoint_name(folder, 0)
        protect = (first,) if self.keep_first and first.with_suffix(".json").exists() else ()
        prune_checkpoints(folder, self.keep, protect=protect)
        self.last_checkpoint = base
        return base

    def resume(self, load: Callable[[dict[str, Tensor], dict[str, Any]], int]) -> int:
        """Restore from the newest intact checkpoint (see the class doc); returns its step."""
        for base in reversed(list_checkpoints(self.checkpoints_dir)):
            try:
                tensors, meta = load_checkpoint(base, kind=self.kind)
            except CheckpointError as e:
                print(f"skipping checkpoint {base.name}: {e}", file=sys.stderr)
                continue
            try:
                step = int(load(tensors, meta))
            except CheckpointError as e:
                raise CheckpointError(f"{base}: {e}") from e
            self.last_checkpoint, self.resumed_step = base, step
            self.dropped = self.metrics.truncate_after(step)
            self.folder.record_provenance("resumed")
            return step
        raise CheckpointError(f"no valid checkpoint in {self.checkpoints_dir} to resume from")

    # --- logging ---------------------------------------------------------------------------
    def log(self, record: dict[str, Any]) -> None:
        """One record (with an integer ``step``) to metrics.jsonl and TensorBoard."""
        self.metrics.append(record)
        log_scalars(self.writer, record, int(record["step"]))

    def _resume_hint(self) -> str:
        last = f"{self.last_checkpoint}.json" if self.last_checkpoint else "none yet"
        cmd = f"; `{self.resume_command} {self.path}` continues from it" if self.resume_command else ""
        return f"the last good checkpoint is intact: {last}{cmd}"

    @contextmanager
    def session(self) -> Iterator[TrainingRun]:
        """The training loop's context: TensorBoard open; failures say where to resume."""
        purge = None if self.resumed_step is None else self.resumed_step + 1
        self.writer = self.folder.tensorboard(purge_step=purge)
        try:
            yield self
        except NonFiniteLoss as e:
            raise NonFiniteLoss(f"{e}.\n{self._resume_hint()} after fixing the cause") from e
        except KeyboardInterrupt:
            print(f"\ninterrupted: {self._resume_hint()}", file=sys.stderr)
            raise
        finally:
            if self.writer is not None:
                self.writer.close()
            self.writer = None


def _check_keep(keep: Any) -> None:
    if not (isinstance(keep, int) and keep >= 1):
        raise ValueError(f"keep={keep!r} is invalid; allowed: an integer >= 1")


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
    xlabel: str = "environment steps",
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
        ax.set_xlabel(xlabel)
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


def write_video(path: str | Path, frames: list[np.ndarray], fps: int = 20) -> Path:
    """Write uint8 [H, W, 3] frames to a GIF (always) or MP4 (needs imageio-ffmpeg)."""
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, frames, duration=1000 / fps, loop=0)
    else:
        try:
            imageio.mimsave(path, frames, fps=fps)
        except Exception as e:
            raise ValueError(f"cannot write video {str(path)!r} ({e}); use a .gif file name") from e
    return path
