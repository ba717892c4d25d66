"""LeRobot v3 export / import round trip through the file format."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq

from vitas.il.data import DemoWriter, open_demos
from vitas.robot.lerobot import main

VIDEO_TOL_MEAN = 4.0  # mean |error| in 0..255 levels for MPEG-4 part 2 (mp4v, yuv420p); measured 2.8
VIDEO_TOL_MAX = 40


def make_demos(path, seed=0):
    rng = np.random.default_rng(seed)
    schema = {"rgb": ((32, 32, 3), np.uint8), "tactile": ((2, 16, 16), np.float32),
              "proprio": ((4,), np.float32), "action": ((3,), np.float32)}
    w = DemoWriter(path, schema, attrs={"task": "toy", "control_hz": 20.0, "tactile_channels": 1,
                                        "env_options": {"image_size": 32}})
    eps = []
    for n in (12, 9):
        yy, xx = np.mgrid[:32, :32]
        base = np.stack([xx * 6, yy * 6, (xx + yy) * 3], -1).astype(np.float64)  # smooth image
        rgb = np.stack([np.clip(base + 4 * t, 0, 255) for t in range(n)]).astype(np.uint8)
        ep = {"rgb": rgb, "tactile": rng.uniform(0, 1, (n, 2, 16, 16)).astype(np.float32),
              "proprio": rng.normal(size=(n, 4)).astype(np.float32),
              "action": rng.uniform(-1, 1, (n, 3)).astype(np.float32)}
        w.add_episode(ep)
        eps.append(ep)
    return eps


def test_round_trip(tmp_path):
    eps = make_demos(tmp_path / "a.zarr")
    assert main(["export", str(tmp_path / "a.zarr"), "--out", str(tmp_path / "le")]) == 0
    le = tmp_path / "le"
    info = json.loads((le / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == 2 and info["total_frames"] == 21
    assert info["features"]["observation.images.head"]["dtype"] == "video"
    assert (le / "videos/observation.images.head/chunk-000/file-000.mp4").is_file()
    assert {"observation.state", "action"} <= set(json.loads((le / "meta/stats.json").read_text()))
    ep_rows = pq.read_table(le / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    assert ep_rows["dataset_from_index"] == [0, 12] and ep_rows["dataset_to_index"] == [12, 21]
    data = pq.read_table(le / "data/chunk-000/file-000.parquet")
    assert data.num_rows == 21 and data.column("episode_index").to_pylist()[11:13] == [0, 1]
    assert pq.read_table(le / "meta/tasks.parquet").to_pandas().index.tolist() == ["toy"]

    assert main(["import", str(le), "--out", str(tmp_path / "b.zarr")]) == 0
    b = open_demos(tmp_path / "b.zarr", require=("action", "rgb", "tactile", "proprio"))
    assert b.episode_lengths.tolist() == [12, 9] and b.attrs["task"] == "toy"
    for i, ep in enumerate(eps):
        got = b.episode(i)
        for k in ("tactile", "proprio", "action"):
            np.testing.assert_array_equal(got[k], ep[k])
        err = np.abs(got["rgb"].astype(int) - ep["rgb"].astype(int))
        assert err.mean() <= VIDEO_TOL_MEAN and err.max() <= VIDEO_TOL_MAX, (err.mean(), err.max())


def test_export_refuses_existing_out(tmp_path):
    make_demos(tmp_path / "a.zarr")
    (tmp_path / "le").mkdir()
    assert main(["export", str(tmp_path / "a.zarr"), "--out", str(tmp_path / "le")]) == 2
