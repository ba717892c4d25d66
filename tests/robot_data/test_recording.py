"""Recording layout, validation, resampling and the real tactile pipeline (vitas import-demos)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vitas.envs.tactile import REAL16_COUNTS_PER_NEWTON, real16_normalise, real16_normalise_counts
from vitas.il.data import open_demos
from vitas.robot.importer import import_recording, main, resample_episode
from vitas.robot.recording import (
    Episode,
    RecordingError,
    Stream,
    load_episode,
    open_session,
    write_session,
    write_stream,
)

ROOT = Path(__file__).resolve().parents[2]


# ---------------------------------------------------------------- the real pipeline
def test_pipeline_known_answers():
    base = np.full((1, 16, 16), 20.0)
    c = base.copy()
    c[0, 0, 0] = 20 + 12 + 50  # 50 above threshold -> the max -> 1
    c[0, 0, 1] = 20 + 12 + 25  # 0.5
    c[0, 0, 2] = 20 + 5  # below threshold -> 0
    out = real16_normalise_counts(c.astype(np.int32), base)
    assert out[0, 0, 0] == 1.0 and out[0, 0, 1] == 0.5 and out[0, 0, 2] == 0 and out.sum() == 1.5
    c[0, 0, 0] = 20 + 12 + 500  # clip at 100
    out = real16_normalise_counts(c, base)
    assert out[0, 0, 0] == 1.0 and out[0, 0, 1] == pytest.approx(0.25)
    weak = base.copy()
    weak[0, 3, 3] = 20 + 12 + 6  # frame max 6 < 12 -> divide by 60
    assert real16_normalise_counts(weak, base)[0, 3, 3] == pytest.approx(0.1)
    assert real16_normalise_counts(base + 12, base).max() == 0.0


def test_sim_path_unchanged_and_shared():
    rng = np.random.default_rng(0)
    raw = rng.uniform(0, 0.15, (2, 16, 16)).astype(np.float32)
    np.testing.assert_array_equal(real16_normalise(raw), real16_normalise_counts(raw.astype(np.float64) * REAL16_COUNTS_PER_NEWTON))
    v = np.clip(raw.astype(np.float64) * REAL16_COUNTS_PER_NEWTON - 12, 0, 100)
    np.testing.assert_allclose(real16_normalise(raw), v / v.max(axis=(1, 2), keepdims=True), rtol=1e-6)


# ---------------------------------------------------------------- resampling known answers
def test_resampling_known_answers():
    tk = np.array([0.0, 0.1, 0.2, 0.3])  # rate 10 Hz from t0 = 0 (latest first stamp)
    counts = np.zeros((40, 16, 16), np.int32) + 10
    t_tac = np.concatenate([np.linspace(-1.0, -0.05, 35), [0.0, 0.12, 0.22, 0.31, 0.4]])[:40]
    counts[36:, 0, 0] = 10 + 12 + np.array([20, 30, 40, 50])  # frames at 0.12, 0.22, 0.31, 0.4
    ep = Episode("e", {
        "camera": Stream(np.array([-0.01, 0.05, 0.15, 0.29, 0.35]), np.arange(5, dtype=np.uint8)[:, None, None, None] * np.ones((5, 2, 2, 3), np.uint8)),
        "tactile_l": Stream(t_tac, counts),
        "state": Stream(np.array([0.0, 0.2, 0.4]), np.array([[0.0, 1.0], [2.0, 1.0], [4.0, 3.0]])),
        "action": Stream(np.array([0.0, 0.11, 0.2, 0.3]), np.array([[0.1], [0.2], [0.3], [0.4]])),
    })
    r = resample_episode(ep, ["l"], rate=10)
    assert len(r["action"]) == len(tk) == 4  # the last t_k <= the earliest last stamp (0.3)
    assert r["rgb"][:, 0, 0, 0].tolist() == [0, 1, 2, 3]  # last frame at or before t_k
    np.testing.assert_allclose(r["proprio"], [[0, 1], [1, 1], [2, 1], [3, 2]])  # linear
    # ZOH: the last command issued before t_k + 0.1
    np.testing.assert_allclose(r["action"][:, 0], [0.1, 0.2, 0.3, 0.4])
    # tactile: baseline 10 (median of the first 30), last frame at or before t_k, max -> 1
    assert r["tactile"].shape == (4, 1, 16, 16)
    assert r["tactile"][:, 0, 0, 0].tolist() == [0.0, 0.0, 1.0, 1.0]
    assert r["tactile"][1].max() == 0.0 and r["tactile"][2, 0].sum() == 1.0


# ---------------------------------------------------------------- a synthetic recording
def make_recording(path: Path, n_episodes: int = 2, seconds: float = 2.0, video: bool = False) -> Path:
    rng = np.random.default_rng(1)
    write_session(path, "toy", ["left", "right"])
    for e in range(n_episodes):
        d = path / f"episode_{e:04d}"
        tc = np.arange(0, seconds, 1 / 15) + 0.001
        write_stream(d, "camera", tc, rng.integers(0, 255, (len(tc), 8, 8, 3), dtype=np.uint8),
                     video_fps=15 if video else None)
        for pad in ("left", "right"):
            tt = np.arange(-0.7, seconds, 1 / 50)
            write_stream(d, f"tactile_{pad}", tt, rng.integers(0, 60, (len(tt), 16, 16)).astype(np.uint16))
        ts = np.arange(0, seconds, 1 / 40)
        write_stream(d, "state", ts, rng.normal(size=(len(ts), 4)).astype(np.float32))
        ta = np.arange(0, seconds, 1 / 20) + 0.004
        write_stream(d, "action", ta, rng.uniform(-1, 1, (len(ta), 3)).astype(np.float32))
        (d / "episode.json").write_text(f'{{"seed": {10 + e}}}')
    return path


def test_import_writes_a_demo_store(tmp_path):
    src = make_recording(tmp_path / "rec")
    assert main([str(src), "--out", str(tmp_path / "d.zarr"), "--rate", "20"]) == 0
    buf = open_demos(tmp_path / "d.zarr", require=("action", "rgb", "tactile", "proprio"))
    assert buf.n_episodes == 2 and buf.episode_seeds.tolist() == [10, 11]
    assert buf.step_shape("tactile") == (2, 16, 16) and buf.step_shape("rgb") == (8, 8, 3)
    assert buf.attrs["tactile_channels"] == 1 and buf.attrs["control_hz"] == 20.0
    assert buf.episode_lengths.tolist() == [39, 39]  # 0.004 .. 1.9333 at 20 Hz


def _break(path: Path, case: str) -> tuple[str, str]:
    d = path / "episode_0001"
    if case == "missing stream":
        for f in (d / "state").iterdir():
            f.unlink()
        (d / "state").rmdir()
        return "state", "missing"
    if case == "non-monotonic":
        t = np.load(d / "action/timestamps.npy")
        t[5] = t[3]
        np.save(d / "action/timestamps.npy", t)
        return "action", "not strictly increasing"
    if case == "dropped frames":
        t, x = np.load(d / "tactile_left/timestamps.npy"), np.load(d / "tactile_left/counts.npy")
        keep = np.ones(len(t), bool)
        keep[40:60] = False
        np.save(d / "tactile_left/timestamps.npy", t[keep])
        np.save(d / "tactile_left/counts.npy", x[keep])
        return "tactile_left", "dropped"
    if case == "shape change":
        f = sorted((d / "camera/frames").iterdir())[7]
        import imageio.v3 as iio

        iio.imwrite(f, np.zeros((9, 8, 3), np.uint8))
        return "camera", "changes shape"
    if case == "wrong dtype":
        x = np.load(d / "tactile_right/counts.npy")
        np.save(d / "tactile_right/counts.npy", x.astype(np.float32))
        return "tactile_right", "dtype"
    if case == "count mismatch":
        x = np.load(d / "state/values.npy")
        np.save(d / "state/values.npy", x[:-3])
        return "state", "timestamps for"
    if case == "action range":
        x = np.load(d / "action/values.npy")
        x[2, 0] = 3.0
        np.save(d / "action/values.npy", x)
        return "action", "outside [-1, 1]"
    raise AssertionError(case)


CASES = ["missing stream", "non-monotonic", "dropped frames", "shape change", "wrong dtype",
         "count mismatch", "action range"]


@pytest.mark.parametrize("case", CASES)
def test_bad_recording_names_episode_and_stream_and_writes_nothing(tmp_path, case, capsys):
    src = make_recording(tmp_path / "rec")
    stream, what = _break(src, case)
    out = tmp_path / "d.zarr"
    with pytest.raises(RecordingError) as e:
        import_recording(src, out, rate=20)
    msg = str(e.value)
    assert "'episode_0001'" in msg and f"stream {stream!r}" in msg and what in msg, msg
    assert main([str(src), "--out", str(out), "--rate", "20"]) == 2
    assert "episode_0001" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]  # nothing partial, no temp


def test_shape_change_between_episodes(tmp_path):
    src = make_recording(tmp_path / "rec")
    d = src / "episode_0001/state"
    np.save(d / "values.npy", np.zeros((len(np.load(d / "timestamps.npy")), 5), np.float32))
    with pytest.raises(RecordingError, match="episode 'episode_0001', stream 'state'.*differs"):
        import_recording(src, tmp_path / "d.zarr", rate=20)
    assert not (tmp_path / "d.zarr").exists()


def test_video_camera_and_session_errors(tmp_path):
    src = make_recording(tmp_path / "rec", n_episodes=1, video=True)
    s = open_session(src)
    ep = load_episode(s, s.episodes[0])
    assert ep.streams["camera"].data.shape == (30, 8, 8, 3)
    with pytest.raises(RecordingError, match="session.json"):
        open_session(tmp_path)


@pytest.mark.slow
def test_worked_example_sim_recording_imports(tmp_path):
    rec, out = tmp_path / "rec", tmp_path / "demos.zarr"
    subprocess.run([sys.executable, str(ROOT / "scripts/make_sim_recording.py"), str(rec),
                    "--episodes", "2", "--max-steps", "60"], check=True, cwd=ROOT)
    subprocess.run([sys.executable, "-m", "vitas.cli", "import-demos", str(rec), "--out", str(out),
                    "--rate", "20"], check=True, cwd=ROOT)
    buf = open_demos(out, require=("action", "rgb", "tactile", "proprio"))
    assert buf.n_episodes == 2 and buf.step_shape("tactile") == (2, 16, 16)
    t = buf.array("tactile")
    assert t.min() >= 0 and t.max() <= 1 and buf.episode(0)["tactile"][0].max() == 0  # baseline removed
