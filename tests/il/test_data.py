"""Demo storage: round trip, validation errors, crash safety, sequence sampling."""

import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import numpy as np
import pytest

from vitas.il.data import (
    DemoDataError,
    DemoSequenceDataset,
    DemoWriter,
    open_demos,
    sequence_starts,
)

SCHEMA = {
    "rgb": ((8, 8, 3), np.uint8),
    "tactile": ((6, 4, 4), np.float32),
    "proprio": ((5,), np.float32),
    "action": ((3,), np.float32),
}


def make_episode(i: int, t: int) -> dict[str, np.ndarray]:
    """Episode i of length t; every value encodes (episode, step) so mix-ups are visible."""
    steps = np.arange(t, dtype=np.float32)
    return {
        "rgb": np.full((t, 8, 8, 3), i, np.uint8) + (np.arange(t) % 7).astype(np.uint8)[:, None, None, None],
        "tactile": np.broadcast_to((i * 100 + steps)[:, None, None, None], (t, 6, 4, 4)).astype(np.float32),
        "proprio": np.broadcast_to((i * 100 + steps)[:, None], (t, 5)).astype(np.float32),
        "action": np.broadcast_to(((i * 100 + steps) / 1000)[:, None], (t, 3)).astype(np.float32),
    }


def write(path, lengths):
    w = DemoWriter(path, SCHEMA, attrs={"task": "unit"}, chunk_steps=4)
    for i, t in enumerate(lengths):
        w.add_episode(make_episode(i, t), seed=10 + i)
    return w


def test_round_trip(tmp_path):
    write(tmp_path / "d.zarr", [5, 9, 3])
    buf = open_demos(tmp_path / "d.zarr")
    assert buf.n_episodes == 3 and buf.n_steps == 17
    assert buf.episode_lengths.tolist() == [5, 9, 3]
    assert buf.episode_seeds.tolist() == [10, 11, 12]
    assert buf.attrs["task"] == "unit" and buf.attrs["keys"]["rgb"]["shape"] == [8, 8, 3]
    for i, t in enumerate([5, 9, 3]):
        got, want = buf.episode(i), make_episode(i, t)
        for k in SCHEMA:
            np.testing.assert_array_equal(got[k], want[k])
            assert got[k].dtype == want[k].dtype


def test_readable_with_plain_zarr(tmp_path):
    import zarr

    write(tmp_path / "d.zarr", [4, 6])
    root = zarr.open_group(str(tmp_path / "d.zarr"), mode="r")
    assert root["meta/episode_ends"][:].tolist() == [4, 10]
    assert root["data/action"].shape == (10, 3)
    assert root["data/rgb"].chunks == (4, 8, 8, 3)


def test_append_mode(tmp_path):
    write(tmp_path / "d.zarr", [4])
    w = DemoWriter(tmp_path / "d.zarr", SCHEMA, mode="a")
    w.add_episode(make_episode(1, 6))
    buf = open_demos(tmp_path / "d.zarr")
    assert buf.episode_lengths.tolist() == [4, 6]
    np.testing.assert_array_equal(buf.episode(1)["proprio"], make_episode(1, 6)["proprio"])
    with pytest.raises(ValueError, match="not empty"):
        DemoWriter(tmp_path / "d.zarr", SCHEMA, mode="w")


def test_missing_key(tmp_path):
    write(tmp_path / "d.zarr", [4])
    with pytest.raises(DemoDataError, match=r"missing key 'data/rgb_wrist'"):
        open_demos(tmp_path / "d.zarr", require=("action", "rgb_wrist"))


def test_missing_episode_ends(tmp_path):
    import shutil

    write(tmp_path / "d.zarr", [4])
    shutil.rmtree(tmp_path / "d.zarr" / "meta" / "episode_ends")
    with pytest.raises(DemoDataError, match="meta/episode_ends"):
        open_demos(tmp_path / "d.zarr")


def test_not_a_zarr_folder(tmp_path):
    (tmp_path / "x").mkdir()
    with pytest.raises(DemoDataError, match="not a zarr group|missing group"):
        open_demos(tmp_path / "x")
    with pytest.raises(DemoDataError, match="does not exist"):
        open_demos(tmp_path / "nope")


@pytest.mark.parametrize(
    "key,shape,dtype,match",
    [
        ("rgb", (8, 8, 4), np.uint8, r"key 'rgb' has per-step shape \(8, 8, 4\)"),
        ("rgb", (8, 8, 3), np.float32, "key 'rgb' has dtype float32, expected uint8"),
        ("action", (3, 1), np.float32, r"key 'action' has per-step shape \(3, 1\)"),
        ("tactile", (6, 4, 4), np.float64, "key 'tactile' has dtype float64"),
    ],
)
def test_wrong_shape_or_dtype(tmp_path, key, shape, dtype, match):
    import zarr

    write(tmp_path / "d.zarr", [4])
    root = zarr.open_group(str(tmp_path / "d.zarr"), mode="a")
    del root["data"][key]
    root["data"].create_array(key, shape=(4, *shape), dtype=dtype)
    with pytest.raises(DemoDataError, match=match):
        open_demos(tmp_path / "d.zarr")
    with pytest.raises(ValueError, match=key):  # the writer refuses such a schema up front
        DemoWriter(tmp_path / "e.zarr", {**SCHEMA, key: (shape, dtype)})


def test_zero_length_episode_names_the_episode(tmp_path):
    import zarr

    write(tmp_path / "d.zarr", [4, 3, 5])
    root = zarr.open_group(str(tmp_path / "d.zarr"), mode="a")
    root["meta/episode_ends"][:] = np.array([4, 4, 12])
    with pytest.raises(DemoDataError, match="episode 1 has length 0"):
        open_demos(tmp_path / "d.zarr")


def test_truncated_array_names_key_and_episode(tmp_path):
    import zarr

    write(tmp_path / "d.zarr", [4, 3, 5])
    root = zarr.open_group(str(tmp_path / "d.zarr"), mode="a")
    root["data/proprio"].resize((9, 5))
    with pytest.raises(DemoDataError, match=r"'data/proprio' has 9 rows.*episode 2"):
        open_demos(tmp_path / "d.zarr")


def test_non_finite_and_out_of_range_values(tmp_path):
    import zarr

    write(tmp_path / "d.zarr", [4, 3])
    root = zarr.open_group(str(tmp_path / "d.zarr"), mode="a")
    root["data/tactile"][5, 0, 0, 0] = np.nan
    with pytest.raises(DemoDataError, match="episode 1, key 'tactile': contains NaN"):
        open_demos(tmp_path / "d.zarr")
    root["data/tactile"][5, 0, 0, 0] = 0.0
    root["data/action"][1, 2] = 3.0
    with pytest.raises(DemoDataError, match="episode 0, key 'action'"):
        open_demos(tmp_path / "d.zarr")


def test_interrupted_before_commit_keeps_complete_episodes(tmp_path, monkeypatch):
    """Data rows written, process dies before episode_ends is grown: the episode is ignored."""
    w = write(tmp_path / "d.zarr", [4, 5])
    ends = w.root["meta/episode_ends"]
    monkeypatch.setattr(type(ends), "resize", _fail_for(ends.path, type(ends).resize))
    with pytest.raises(KeyboardInterrupt):
        w.add_episode(make_episode(2, 6))
    monkeypatch.undo()
    buf = open_demos(tmp_path / "d.zarr")
    assert buf.episode_lengths.tolist() == [4, 5]
    assert buf.root["data/action"].shape[0] == 15  # the debris is there, and ignored
    w2 = DemoWriter(tmp_path / "d.zarr", SCHEMA, mode="a")  # reopen trims and continues
    w2.add_episode(make_episode(2, 2))
    buf = open_demos(tmp_path / "d.zarr")
    assert buf.episode_lengths.tolist() == [4, 5, 2]
    np.testing.assert_array_equal(buf.episode(2)["action"], make_episode(2, 2)["action"])


def test_interrupted_mid_commit_drops_only_that_episode(tmp_path, monkeypatch):
    """episode_ends grown but its new entry never written (trailing 0): dropped with a warning."""
    w = write(tmp_path / "d.zarr", [4, 5])
    ends = w.root["meta/episode_ends"]
    monkeypatch.setattr(type(ends), "__setitem__", _fail_for(ends.path, type(ends).__setitem__))
    with pytest.raises(KeyboardInterrupt):
        w.add_episode(make_episode(2, 6))
    monkeypatch.undo()
    with pytest.warns(UserWarning, match="uncommitted"):
        buf = open_demos(tmp_path / "d.zarr")
    assert buf.episode_lengths.tolist() == [4, 5]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        DemoWriter(tmp_path / "d.zarr", SCHEMA, mode="a").add_episode(make_episode(2, 3))
    assert open_demos(tmp_path / "d.zarr").episode_lengths.tolist() == [4, 5, 3]


def _fail_for(path, orig):
    def wrapper(self, *a, **kw):
        if self.path == path:
            raise KeyboardInterrupt("simulated kill")
        return orig(self, *a, **kw)

    return wrapper


def test_killed_writer_process_keeps_every_committed_episode(tmp_path):
    """A real SIGKILL at an arbitrary moment of a writing process."""
    out = tmp_path / "d.zarr"
    code = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_data import SCHEMA, make_episode
        from vitas.il.data import DemoWriter
        w = DemoWriter({str(out)!r}, SCHEMA, chunk_steps=4)
        i = 0
        while True:
            w.add_episode(make_episode(i % 50, 7 + i % 5))
            print(i, flush=True)
            i += 1
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    committed = -1
    deadline = time.time() + 60
    while committed < 3 and time.time() < deadline:
        committed = int(proc.stdout.readline())
    time.sleep(0.037)  # land somewhere inside a later episode
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert committed >= 3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        buf = open_demos(out)
    assert buf.n_episodes >= committed + 1
    for i in range(buf.n_episodes):
        want = make_episode(i % 50, 7 + i % 5)
        got = buf.episode(i)
        for k in SCHEMA:
            np.testing.assert_array_equal(got[k], want[k])


def test_sequence_starts_known_answer():
    # L = 5, horizon 4, pad_before 1, pad_after 2: starts -1 .. 5 - 4 + 2 = 3
    idx = sequence_starts(np.array([5, 1]), horizon=4, pad_before=1, pad_after=2)
    assert idx[:, 1][idx[:, 0] == 0].tolist() == [-1, 0, 1, 2, 3]
    assert idx[:, 1][idx[:, 0] == 1].tolist() == [-1]  # a 1-step episode still gives a window


def test_dataset_windows_and_edge_padding(tmp_path):
    write(tmp_path / "d.zarr", [5, 9])
    ds = DemoSequenceDataset(open_demos(tmp_path / "d.zarr"), ("rgb", "tactile", "proprio"),
                             horizon=4, n_obs_steps=2, n_action_steps=3)
    first = ds[0]  # episode 0, start -1: step 0 repeated at the front
    assert first["obs"]["proprio"][:, 0].tolist() == [0.0, 0.0]
    np.testing.assert_allclose(first["action"][:, 0].numpy(), np.array([0, 0, 1, 2]) / 1000, rtol=1e-6)
    assert first["episode"] == 0 and first["t"] == 0
    assert first["obs"]["rgb"].shape == (2, 8, 8, 3) and first["obs"]["tactile"].shape == (2, 6, 4, 4)
    # the last window of episode 0 starts at 5 - 4 + 2 = 3: steps 3, 4, 4, 4
    last = ds[int(np.flatnonzero(ds.index[:, 0] == 0)[-1])]
    np.testing.assert_allclose(last["action"][:, 0].numpy(), np.array([3, 4, 4, 4]) / 1000, rtol=1e-6)
    # episode 1's values start at 100: no mixing across episodes
    mid = ds[int(np.flatnonzero(ds.index[:, 0] == 1)[0])]
    assert mid["obs"]["proprio"][:, 0].tolist() == [100.0, 100.0]
    sub = DemoSequenceDataset(open_demos(tmp_path / "d.zarr"), ("proprio",), 4, 2, 3, episodes=[1])
    assert len(sub) == 9 - 4 + 2 + 1 + 1 and sub[0]["episode"] == 1
    with pytest.raises(DemoDataError, match="rgb_side"):
        DemoSequenceDataset(open_demos(tmp_path / "d.zarr"), ("rgb_side",))


def test_epoch_order_segments_are_consecutive_windows_of_one_episode():
    from vitas.il.data import epoch_order, sequence_starts

    index = sequence_starts(np.array([7, 12, 5]), horizon=4, pad_before=1, pad_after=3)
    n = len(index)
    rng = np.random.default_rng([0, 0])
    # default: exactly the permutation the trainer drew before
    assert np.array_equal(epoch_order(index, rng), np.random.default_rng([0, 0]).permutation(n))
    order = epoch_order(index, np.random.default_rng(1), segment_length=4)
    assert sorted(order.tolist()) == list(range(n))  # every window once
    # cut the order back into its segments: each is consecutive windows of one episode
    k, segs = 0, []
    while k < n:
        ep, run = index[order[k], 0], [order[k]]
        while k + len(run) < n and len(run) < 4 and order[k + len(run)] == run[-1] + 1 \
                and index[order[k + len(run)], 0] == ep:
            run.append(order[k + len(run)])
        segs.append(run)
        k += len(run)
    for run in segs:
        assert len({int(index[i, 0]) for i in run}) == 1
        assert np.array_equal(index[run, 1], index[run[0], 1] + np.arange(len(run)))
    assert max(len(r) for r in segs) == 4
