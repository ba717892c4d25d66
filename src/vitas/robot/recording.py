"""The on-disk layout of a teleoperation recording, its loading and validation (docs/robot.md).

A recording session is a folder::

  SESSION/
    session.json                 {"format": "vitas-recording", "version": 1, "task": str,
                                  "pads": ["left", "right"], "tactile_grid": [16, 16]}
    episode_0000/                one folder per episode (any name; sorted by name)
      episode.json               optional: {"seed": int, ...}, copied into the demo attrs
      camera/timestamps.npy      float64 [N] seconds, the host clock shared by every stream
      camera/frames/000000.png   N frames (PNG or JPEG, RGB uint8, sorted by name) ...
      camera/video.mp4           ... or one video of N frames (instead of frames/)
      tactile_<pad>/timestamps.npy   float64 [N]
      tactile_<pad>/counts.npy       integer [N, 16, 16] raw sensor counts (no baseline removed)
      state/timestamps.npy, state/values.npy      float [N, D] robot state (e.g. eef pose, gripper)
      action/timestamps.npy, action/values.npy    float [N, A] commanded action, in [-1, 1]

Every stream has its own timestamps (its own rate, jitter allowed). ``load_episode`` validates
a whole episode and raises ``RecordingError`` naming the episode and the stream.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "vitas-recording"
VERSION = 1
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
BASELINE_FRAMES = 30  # the real pipeline's baseline: median of the first 30 tactile frames
DEFAULT_MAX_DROP = 0.05  # tolerated fraction of dropped frames per stream
GAP_FACTOR = 1.5  # an interval above GAP_FACTOR x the median interval holds dropped frames


class RecordingError(ValueError):
    """A recording is missing, malformed or inconsistent (names the episode and stream)."""


@dataclass
class Stream:
    """One stream of an episode: timestamps [N] and data [N, ...]."""

    t: np.ndarray
    data: np.ndarray


@dataclass
class Session:
    path: Path
    task: str
    pads: list[str]
    grid: tuple[int, int]
    info: dict[str, Any]

    @property
    def episodes(self) -> list[Path]:
        return sorted(p for p in self.path.iterdir() if p.is_dir())

    def stream_names(self) -> list[str]:
        return ["camera", *(f"tactile_{p}" for p in self.pads), "state", "action"]


@dataclass
class Episode:
    name: str
    streams: dict[str, Stream]
    meta: dict[str, Any] = field(default_factory=dict)


def open_session(path: str | Path) -> Session:
    """Read and check SESSION/session.json; RecordingError when absent or malformed."""
    p = Path(path)
    f = p / "session.json"
    if not f.is_file():
        raise RecordingError(f"recording={str(p)!r}: missing session.json (see docs/robot.md)")
    try:
        info = json.loads(f.read_text())
    except json.JSONDecodeError as e:
        raise RecordingError(f"{f}: not valid JSON: {e}") from e
    if info.get("format") != FORMAT or int(info.get("version", 0)) != VERSION:
        raise RecordingError(f"{f}: format/version {info.get('format')!r}/{info.get('version')!r}, "
                             f"expected {FORMAT!r}/{VERSION}")
    pads = info.get("pads")
    if not isinstance(pads, list) or not pads or not all(isinstance(x, str) and x for x in pads):
        raise RecordingError(f"{f}: 'pads' must be a non-empty list of pad names, got {pads!r}")
    grid = tuple(int(g) for g in info.get("tactile_grid", (16, 16)))
    s = Session(p, str(info.get("task", "")), pads, grid, info)  # type: ignore[arg-type]
    if not s.episodes:
        raise RecordingError(f"recording={str(p)!r}: no episode folders")
    return s


def _load_npy(f: Path, where: str) -> np.ndarray:
    if not f.is_file():
        raise RecordingError(f"{where}: missing {f.name}")
    try:
        return np.load(f, allow_pickle=False)
    except Exception as e:  # numpy raises several types for a damaged file
        raise RecordingError(f"{where}: cannot read {f.name}: {e}") from e


def read_video(f: Path) -> np.ndarray:
    """All frames of a video file as uint8 [N, H, W, 3] RGB (OpenCV's FFmpeg)."""
    import cv2

    cap = cv2.VideoCapture(str(f))
    frames = []
    try:
        while True:
            ok, bgr = cap.read()
            if not ok:
                break
            frames.append(bgr[..., ::-1])
    finally:
        cap.release()
    if not frames:
        raise RecordingError(f"{f}: no frame could be decoded")
    return np.ascontiguousarray(np.stack(frames))


def write_video(f: Path, frames: np.ndarray, fps: float) -> None:
    """Write uint8 [N, H, W, 3] RGB frames as MPEG-4 part 2 (fourcc mp4v) in an .mp4 file."""
    import cv2

    _n, h, w, _ = frames.shape
    vw = cv2.VideoWriter(str(f), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
    if not vw.isOpened():
        raise RuntimeError(f"OpenCV cannot write {f}")
    try:
        for x in frames:
            vw.write(np.ascontiguousarray(x[..., ::-1]))
    finally:
        vw.release()


def _load_camera(d: Path, where: str) -> np.ndarray:
    frames_dir, video = d / "frames", d / "video.mp4"
    if video.is_file():
        return read_video(video)
    if not frames_dir.is_dir():
        raise RecordingError(f"{where}: missing frames/ (PNG/JPEG files) or video.mp4")
    import imageio.v3 as iio

    files = sorted(f for f in frames_dir.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise RecordingError(f"{where}: frames/ holds no PNG/JPEG file")
    imgs = []
    for f in files:
        x = np.asarray(iio.imread(f))
        if x.ndim != 3 or x.shape[-1] not in (3, 4) or x.dtype != np.uint8:
            raise RecordingError(f"{where}: frame {f.name} is {x.dtype} {x.shape}, expected uint8 [H, W, 3]")
        if imgs and x.shape[:2] != imgs[0].shape[:2]:
            raise RecordingError(f"{where}: frame {f.name} changes shape {imgs[0].shape[:2]} -> {x.shape[:2]}")
        imgs.append(x[..., :3])
    return np.stack(imgs)


def check_timestamps(t: np.ndarray, n: int, where: str, max_drop: float) -> None:
    """1-D, finite, strictly increasing, one per sample, and at most ``max_drop`` dropped."""
    if t.ndim != 1 or not np.issubdtype(t.dtype, np.floating):
        raise RecordingError(f"{where}: timestamps must be float [N] seconds, got {t.dtype} {t.shape}")
    if len(t) != n:
        raise RecordingError(f"{where}: {len(t)} timestamps for {n} samples")
    if n < 2:
        raise RecordingError(f"{where}: {n} sample(s); a stream needs at least 2")
    if not np.isfinite(t).all():
        raise RecordingError(f"{where}: timestamps contain NaN or inf")
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if len(bad):
        i = int(bad[0])
        raise RecordingError(f"{where}: timestamps not strictly increasing at sample {i + 1} "
                             f"({t[i]:.6f} -> {t[i + 1]:.6f})")
    med = float(np.median(dt))
    gaps = dt[dt > GAP_FACTOR * med]
    dropped = int(np.sum(np.maximum(np.round(gaps / med) - 1, 1)))
    if dropped > max_drop * (n + dropped):
        raise RecordingError(f"{where}: about {dropped} dropped frame(s) of {n + dropped} "
                             f"({dropped / (n + dropped):.1%} > tolerance {max_drop:.1%}); "
                             f"largest gap {float(dt.max()):.4f} s at a median interval {med:.4f} s")


def load_episode(session: Session, ep_dir: Path, max_drop: float = DEFAULT_MAX_DROP) -> Episode:
    """Load and validate every stream of one episode folder."""
    name = ep_dir.name
    streams: dict[str, Stream] = {}
    for s in session.stream_names():
        where = f"episode {name!r}, stream {s!r}"
        d = ep_dir / s
        if not d.is_dir():
            raise RecordingError(f"{where}: missing stream folder {s}/")
        t = _load_npy(d / "timestamps.npy", where)
        if s == "camera":
            x = _load_camera(d, where)
        elif s.startswith("tactile_"):
            x = _load_npy(d / "counts.npy", where)
            if not np.issubdtype(x.dtype, np.integer):
                raise RecordingError(f"{where}: counts have dtype {x.dtype}, expected an integer "
                                     "dtype (raw sensor counts)")
            if x.ndim != 3 or tuple(x.shape[1:]) != session.grid:
                raise RecordingError(f"{where}: counts have shape {x.shape}, expected [N, "
                                     f"{session.grid[0]}, {session.grid[1]}]")
            if len(x) < BASELINE_FRAMES:
                raise RecordingError(f"{where}: {len(x)} frames; the baseline needs the first "
                                     f"{BASELINE_FRAMES}")
        else:
            x = _load_npy(d / "values.npy", where)
            if not np.issubdtype(x.dtype, np.floating):
                raise RecordingError(f"{where}: values have dtype {x.dtype}, expected float")
            if x.ndim != 2 or x.shape[1] < 1:
                raise RecordingError(f"{where}: values have shape {x.shape}, expected [N, D]")
            if not np.isfinite(x).all():
                raise RecordingError(f"{where}: values contain NaN or inf")
            if s == "action" and np.abs(x).max() > 1.0 + 1e-6:
                raise RecordingError(f"{where}: actions up to {np.abs(x).max():.3f} outside [-1, 1] "
                                     "(scale commands to [-1, 1] before recording)")
        check_timestamps(np.asarray(t), len(x), where, max_drop)
        streams[s] = Stream(np.asarray(t, np.float64), x)
    meta: dict[str, Any] = {}
    mf = ep_dir / "episode.json"
    if mf.is_file():
        try:
            meta = json.loads(mf.read_text())
        except json.JSONDecodeError as e:
            raise RecordingError(f"episode {name!r}: episode.json is not valid JSON: {e}") from e
    return Episode(name, streams, meta)


def write_stream(ep_dir: Path, name: str, t: np.ndarray, data: np.ndarray,
                 video_fps: float | None = None) -> None:
    """Write one stream in the layout (camera: PNG frames, or video.mp4 when ``video_fps``)."""
    d = ep_dir / name
    d.mkdir(parents=True, exist_ok=True)
    np.save(d / "timestamps.npy", np.asarray(t, np.float64))
    if name == "camera":
        if video_fps:
            write_video(d / "video.mp4", np.asarray(data, np.uint8), video_fps)
        else:
            import imageio.v3 as iio

            (d / "frames").mkdir(exist_ok=True)
            for i, x in enumerate(data):
                iio.imwrite(d / "frames" / f"{i:06d}.png", np.asarray(x, np.uint8))
    elif name.startswith("tactile_"):
        np.save(d / "counts.npy", data)
    else:
        np.save(d / "values.npy", data)


def write_session(path: Path, task: str, pads: list[str], grid: tuple[int, int] = (16, 16),
                  **extra: Any) -> None:
    path.mkdir(parents=True, exist_ok=True)
    info = {"format": FORMAT, "version": VERSION, "task": task, "pads": list(pads),
            "tactile_grid": list(grid), **extra}
    (path / "session.json").write_text(json.dumps(info, indent=2))
