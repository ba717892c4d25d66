"""LeRobot v3 dataset interop through the file format (no ``lerobot`` dependency).

``vitas lerobot export DEMOS.zarr --out DIR [--fps 20] [--task TEXT]`` and
``vitas lerobot import DIR --out DEMOS.zarr``. Layout written (docs/robot.md, "LeRobot interop")::

  DIR/meta/info.json                           codebase_version "v3.0", fps, features, paths
  DIR/meta/stats.json                          per feature min / max / mean / std / count
  DIR/meta/tasks.parquet                       index "task" (text) -> task_index
  DIR/meta/episodes/chunk-000/file-000.parquet one row per episode (lengths, file offsets)
  DIR/data/chunk-000/file-000.parquet          one row per frame (every episode in one file)
  DIR/videos/<key>/chunk-000/file-000.mp4      every episode's frames of a camera, concatenated

Keys: rgb -> observation.images.head (rgb_wrist/rgb_side -> .wrist/.side), proprio ->
observation.state, tactile -> observation.tactile [P, H, W] float32, action -> action.
Videos are MPEG-4 part 2 (OpenCV's FFmpeg, yuv420p): lossy, see the round-trip tolerance.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

from vitas.il.data import IMAGE_KEYS, DemoWriter, open_demos
from vitas.robot.recording import read_video, write_video

PROG = "vitas lerobot"
CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
NAMES = {"rgb": "observation.images.head", "rgb_wrist": "observation.images.wrist",
         "rgb_side": "observation.images.side", "proprio": "observation.state",
         "tactile": "observation.tactile", "action": "action"}
KEYS = {v: k for k, v in NAMES.items()}


def _nested(x: np.ndarray) -> Any:
    """[N, *shape] -> a pyarrow (nested) fixed-size-list column of N rows."""
    import pyarrow as pa

    arr: Any = pa.array(np.ascontiguousarray(x).reshape(-1))
    for d in reversed(x.shape[1:]):
        arr = pa.FixedSizeListArray.from_arrays(arr, int(d))
    return arr


def _unnested(col: Any, shape: list[int], dtype: str) -> np.ndarray:
    a = col.combine_chunks() if hasattr(col, "combine_chunks") else col
    for _ in shape:
        a = a.flatten()
    return np.asarray(a.to_numpy(zero_copy_only=False), dtype).reshape(-1, *shape)


def _stats(x: np.ndarray, image: bool) -> dict[str, Any]:
    if image:  # LeRobot: per channel, in [0, 1], shape [3, 1, 1]
        v = x.reshape(-1, 3).astype(np.float64) / 255.0
        f = lambda a: a.reshape(3, 1, 1).tolist()
        return {"min": f(v.min(0)), "max": f(v.max(0)), "mean": f(v.mean(0)), "std": f(v.std(0)),
                "count": [len(x)]}
    v = x.astype(np.float64)
    return {"min": v.min(0).tolist(), "max": v.max(0).tolist(), "mean": v.mean(0).tolist(),
            "std": v.std(0).tolist(), "count": [len(x)]}


def export_lerobot(demos: str | Path, out: str | Path, fps: float | None = None,
                   task: str | None = None) -> dict[str, Any]:
    """Write a demo store as a LeRobot v3 dataset folder (atomically: temp folder + rename)."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    buf = open_demos(demos)
    out = Path(out)
    if out.exists():
        raise ValueError(f"out={str(out)!r} exists")
    fps = float(fps or buf.attrs.get("control_hz", 20))
    task = task or buf.attrs.get("task") or "task"
    lengths = buf.episode_lengths.astype(np.int64)
    n = int(lengths.sum())
    ep_index = np.repeat(np.arange(len(lengths)), lengths)
    frame_index = np.concatenate([np.arange(k) for k in lengths])
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        for d in ("meta/episodes/chunk-000", "data/chunk-000"):
            (tmp / d).mkdir(parents=True)
        features: dict[str, Any] = {}
        cols: dict[str, Any] = {}
        stats: dict[str, Any] = {}
        videos = []
        for k in buf.keys:
            if k not in NAMES:
                continue
            name, x = NAMES[k], buf.array(k)
            if k in IMAGE_KEYS:
                h, w, c = x.shape[1:]
                f = tmp / VIDEO_PATH.format(video_key=name, chunk_index=0, file_index=0)
                f.parent.mkdir(parents=True)
                write_video(f, x, fps)
                videos.append(name)
                features[name] = {"dtype": "video", "shape": [h, w, c],
                                  "names": ["height", "width", "channels"],
                                  "info": {"video.height": h, "video.width": w, "video.codec": "mpeg4",
                                           "video.pix_fmt": "yuv420p", "video.is_depth_map": False,
                                           "video.fps": fps, "video.channels": c, "has_audio": False}}
            else:
                features[name] = {"dtype": str(x.dtype), "shape": list(x.shape[1:]), "names": None}
                cols[name] = _nested(x)
            stats[name] = _stats(x, k in IMAGE_KEYS)
        scalars = {"timestamp": (frame_index / fps).astype(np.float32), "frame_index": frame_index,
                   "episode_index": ep_index, "index": np.arange(n, dtype=np.int64),
                   "task_index": np.zeros(n, np.int64)}
        for name, v in scalars.items():
            features[name] = {"dtype": str(v.dtype), "shape": [1], "names": None}
            cols[name] = pa.array(v)
            stats[name] = _stats(v[:, None], False)
        pq.write_table(pa.table(cols), tmp / DATA_PATH.format(chunk_index=0, file_index=0))
        ends = np.cumsum(lengths)
        starts = ends - lengths
        ep = {"episode_index": np.arange(len(lengths)), "tasks": [[task]] * len(lengths),
              "length": lengths, "data/chunk_index": np.zeros(len(lengths), np.int64),
              "data/file_index": np.zeros(len(lengths), np.int64),
              "dataset_from_index": starts, "dataset_to_index": ends}
        for v in videos:
            ep[f"videos/{v}/chunk_index"] = np.zeros(len(lengths), np.int64)
            ep[f"videos/{v}/file_index"] = np.zeros(len(lengths), np.int64)
            ep[f"videos/{v}/from_timestamp"] = starts / fps
            ep[f"videos/{v}/to_timestamp"] = ends / fps
        ep["meta/episodes/chunk_index"] = np.zeros(len(lengths), np.int64)
        ep["meta/episodes/file_index"] = np.zeros(len(lengths), np.int64)
        pq.write_table(pa.table(ep), tmp / EPISODES_PATH)
        pd.DataFrame({"task_index": [0]}, index=pd.Index([task], name="task")).to_parquet(
            tmp / "meta/tasks.parquet")
        info = {"codebase_version": CODEBASE_VERSION, "robot_type": buf.attrs.get("robot_type"),
                "total_episodes": len(lengths), "total_frames": n, "total_tasks": 1,
                "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
                "fps": fps, "splits": {"train": f"0:{len(lengths)}"}, "data_path": DATA_PATH,
                "video_path": VIDEO_PATH if videos else None, "features": features,
                "vitas_demo": {k: v for k, v in buf.attrs.items() if k != "keys"}}
        (tmp / "meta/info.json").write_text(json.dumps(info, indent=2))
        (tmp / "meta/stats.json").write_text(json.dumps(stats))
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"episodes": len(lengths), "frames": n, "videos": videos}


def import_lerobot(root: str | Path, out: str | Path) -> dict[str, Any]:
    """Read a LeRobot v3 dataset folder (as written above, or by LeRobot with these feature
    names and video features in one file per chunk) into a new demo store."""
    import pyarrow.parquet as pq

    root = Path(root)
    info = json.loads((root / "meta/info.json").read_text())
    if not str(info.get("codebase_version", "")).startswith("v3"):
        raise ValueError(f"{root}: codebase_version {info.get('codebase_version')!r}; only v3.x is read")
    feats, fps = info["features"], float(info["fps"])
    if "action" not in feats:
        raise ValueError(f"{root}: no 'action' feature (has {sorted(feats)})")
    eps = pq.read_table(sorted((root / "meta/episodes").rglob("*.parquet"))).to_pydict()
    tables = [pq.read_table(f) for f in sorted((root / "data").rglob("*.parquet"))]
    import pyarrow as pa

    data = pa.concat_tables(tables)
    order = np.argsort(np.asarray(data.column("index").to_numpy()), kind="stable")
    data = data.take(order)
    arrays: dict[str, np.ndarray] = {}
    for name, f in feats.items():
        k = KEYS.get(name)
        if k is None:
            continue
        if f["dtype"] == "video":
            frames = []
            cache: dict[tuple[int, int], np.ndarray] = {}
            for i in range(len(eps["episode_index"])):
                c, fi = int(eps[f"videos/{name}/chunk_index"][i]), int(eps[f"videos/{name}/file_index"][i])
                if (c, fi) not in cache:
                    cache[(c, fi)] = read_video(root / info["video_path"].format(
                        video_key=name, chunk_index=c, file_index=fi))
                s = round(float(eps[f"videos/{name}/from_timestamp"][i]) * fps)
                frames.append(cache[(c, fi)][s : s + int(eps["length"][i])])
            arrays[k] = np.concatenate(frames)
        else:
            arrays[k] = _unnested(data.column(name), f["shape"], f["dtype"]).astype(
                np.float32 if k != "rgb" else np.uint8)
    lengths = np.asarray(eps["length"], np.int64)
    ends = np.cumsum(lengths)
    schema = {k: (tuple(v.shape[1:]), v.dtype) for k, v in arrays.items()}
    attrs = {**info.get("vitas_demo", {}), "control_hz": fps, "source": {"lerobot": str(root)}}
    attrs.setdefault("env_options", {})
    if "rgb" in arrays:
        attrs["env_options"]["image_size"] = int(arrays["rgb"].shape[1])
    out = Path(out)
    if out.exists():
        raise ValueError(f"out={str(out)!r} exists")
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        w = DemoWriter(tmp, schema, attrs=attrs)
        for s, e in zip(ends - lengths, ends):
            w.add_episode({k: v[s:e] for k, v in arrays.items()})
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"episodes": len(lengths), "frames": int(ends[-1]) if len(ends) else 0}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description="LeRobot v3 dataset export / import")
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("export", help="demos.zarr -> LeRobot v3 folder")
    e.add_argument("demos")
    e.add_argument("--out", required=True)
    e.add_argument("--fps", type=float, default=None, help="default: the store's control_hz")
    e.add_argument("--task", default=None, help="task text (default: the store's task)")
    i = sub.add_parser("import", help="LeRobot v3 folder -> demos.zarr")
    i.add_argument("root")
    i.add_argument("--out", required=True)
    a = p.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        r = (export_lerobot(a.demos, a.out, a.fps, a.task) if a.cmd == "export"
             else import_lerobot(a.root, a.out))
    except (ValueError, OSError, KeyError) as err:
        print(f"{PROG} {a.cmd}: error: {err}", file=sys.stderr)
        return 2
    print(f"{PROG} {a.cmd}: wrote {a.out}: {r}")
    return 0
