"""The policy server (``vitas serve``) and client: the same actions as the in-process bundle,
fuzzing with bad messages (error replies, the server keeps serving), one robot at a time, the
security defaults, a 1000-request load test and a closed loop on the simulated real16 task."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections import deque

import msgpack
import numpy as np
import pytest
import torch
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tests.robot.test_bundle import random_obs, tiny_policy
from vitas import envs
from vitas import policy as bundles
from vitas.client import PolicyClient, ServerError, encode_array, encode_jpeg, pack
from vitas.il import onnx_step
from vitas.il.policy import PolicyShapes
from vitas.serve import PolicyServer, check_bind
from vitas.serve import main as serve_main

TOKEN = "correct-horse-battery-staple"


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory):
    torch.set_num_threads(1)
    return bundles.save_diffusion_bundle(tiny_policy(), tmp_path_factory.mktemp("serve") / "b")


@pytest.fixture
def server(bundle_dir):
    srv = PolicyServer(bundles.load(bundle_dir, seed=0), port=0)
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture
def token_server(bundle_dir):
    srv = PolicyServer(bundles.load(bundle_dir, seed=0), port=0, token=TOKEN, auth_timeout=30)
    srv.start()
    yield srv
    srv.stop()


def raw(port):
    return connect(f"ws://127.0.0.1:{port}", compression=None, proxy=None, max_size=None, legacy=True)


def ask(ws, msg):
    ws.send(msg if isinstance(msg, (bytes, str)) else pack(msg))
    return msgpack.unpackb(ws.recv(timeout=30), raw=False)


def wire_obs(obs):
    return {k: encode_array(v) for k, v in obs.items()}


def test_client_matches_in_process_bundle(server, bundle_dir):
    local = bundles.load(bundle_dir)
    with PolicyClient("127.0.0.1", server.port) as pc:
        spec = pc.spec()
        assert spec.to_dict() == local.spec.to_dict()
        zero = pc.example_observation()
        assert {k: (v.shape, v.dtype.name) for k, v in zero.items()} == {
            k: (s.shape, s.dtype) for k, s in spec.obs.items()}
        a = pc.act(zero)
        assert a.shape == spec.action.shape and a.dtype == np.float32
        rng = np.random.default_rng(0)
        frames = [random_obs(spec, rng) for _ in range(3)]
        for episode_seed in (5, 6):
            pc.reset(seed=episode_seed)
            local.reset(seed=episode_seed)
            for f in frames:
                np.testing.assert_array_equal(pc.act(f), local.act(f))


def test_jpeg_images_are_accepted(server):
    with PolicyClient("127.0.0.1", server.port, jpeg=True) as pc:
        obs = random_obs(pc.spec(), np.random.default_rng(1))
        assert pc.act(obs).shape == pc.spec().action.shape


def test_fuzzing_gets_error_replies_and_the_server_keeps_serving(token_server):
    spec = token_server.spec
    good = random_obs(spec, np.random.default_rng(2))
    ws = raw(token_server.port)
    # before authentication
    assert ask(ws, "a text frame")["code"] == "bad_frame"
    assert ask(ws, b"\xc1\xc1\xc1")["code"] == "bad_frame"  # 0xc1 is never valid msgpack
    assert ask(ws, b"\x92\x01\x02")["code"] == "bad_frame"  # a list, not a map
    assert ask(ws, b"")["code"] == "bad_frame"
    assert ask(ws, {"no": "type"})["code"] == "bad_type"
    assert ask(ws, {"type": "launch-missiles"})["code"] == "bad_type"
    assert ask(ws, {"type": "act", "obs": wire_obs(good)})["code"] == "not_authenticated"
    assert ask(ws, {"type": "hello"})["code"] == "unauthorized"
    assert ask(ws, {"type": "hello", "token": "wrong-token-wrong-token"})["code"] == "unauthorized"
    assert ask(ws, {"type": "hello", "token": 12345})["code"] == "unauthorized"
    assert ask(ws, {"type": "hello", "token": TOKEN, "protocol": 99})["code"] == "protocol"
    r = ask(ws, {"type": "hello", "token": TOKEN, "id": 1})
    assert r["type"] == "hello" and r["id"] == 1 and r["spec"]["action"]["shape"] == [4, 3]
    # authenticated: bad requests
    bad = {
        "missing obs": ({"type": "act"}, "missing_field"),
        "obs not a map": ({"type": "act", "obs": [1, 2]}, "bad_field"),
        "missing key": ({"type": "act", "obs": {k: v for k, v in wire_obs(good).items() if k != "tactile"}},
                        "missing_field"),
        "array not a map": ({"type": "act", "obs": {**wire_obs(good), "rgb": b"xx"}}, "bad_field"),
        "array no data": ({"type": "act", "obs": {**wire_obs(good), "proprio": {"dtype": "float32",
                                                                                 "shape": [4]}}},
                          "missing_field"),
        "wrong shape": ({"type": "act", "obs": {**wire_obs(good),
                                                "tactile": encode_array(np.zeros((2, 8, 8), np.float32))}},
                        "bad_shape"),
        "shape not ints": ({"type": "act", "obs": {**wire_obs(good), "proprio": {
            "dtype": "float32", "shape": ["4"], "data": b"\0" * 16}}}, "bad_shape"),
        "data length": ({"type": "act", "obs": {**wire_obs(good), "proprio": {
            "dtype": "float32", "shape": [4], "data": b"\0" * 15}}}, "bad_shape"),
        "wrong dtype": ({"type": "act", "obs": {**wire_obs(good),
                                                "tactile": encode_array(good["tactile"].astype(np.uint8))}},
                        "bad_dtype"),
        "float64": ({"type": "act", "obs": {**wire_obs(good), "proprio": {
            "dtype": "float64", "shape": [4], "data": b"\0" * 32}}}, "bad_dtype"),
        "nan": ({"type": "act", "obs": {**wire_obs(good),
                                        "proprio": encode_array(np.array([0, np.nan, 0, 0], np.float32))}},
                "non_finite"),
        "inf": ({"type": "act", "obs": {**wire_obs(good),
                                        "tactile": encode_array(np.full((2, 16, 16), np.inf, np.float32))}},
                "non_finite"),
        "bad jpeg": ({"type": "act", "obs": {**wire_obs(good), "rgb": {"jpeg": b"\xff\xd8garbage"}}},
                     "bad_image"),
        "jpeg wrong size": ({"type": "act", "obs": {**wire_obs(good),
                                                    "rgb": encode_jpeg(np.zeros((32, 32, 3), np.uint8))}},
                            "bad_shape"),
        "jpeg tactile": ({"type": "act", "obs": {**wire_obs(good), "tactile": {"jpeg": b"x"}}}, "bad_field"),
        "seed": ({"type": "reset", "seed": "zero"}, "bad_field"),
        "negative seed": ({"type": "reset", "seed": -1}, "bad_field"),
    }
    for name, (msg, code) in bad.items():
        r = ask(ws, {**msg, "id": name})
        assert (r["type"], r["code"], r["id"]) == ("error", code, name), (name, r)
    oversized = pack({"type": "act", "pad": b"\0" * spec.max_message_bytes})
    assert ask(ws, oversized)["code"] == "too_large"
    r = ask(ws, {"type": "act", "id": 7, "obs": wire_obs(good)})  # still serving
    assert r["type"] == "action" and r["id"] == 7 and r["action"]["shape"] == [4, 3]
    # a frame beyond the hard limit closes this socket (1009), the server serves the next client
    with pytest.raises(ConnectionClosed):  # raised by send or by recv, whichever sees the close
        ws.send(b"\0" * (5 * spec.max_message_bytes))
        ws.recv(timeout=30)
    with PolicyClient("127.0.0.1", token_server.port, token=TOKEN) as pc:
        assert pc.act(good).shape == (4, 3)


def test_token_is_required_and_repeated_failures_close(token_server):
    with pytest.raises(ServerError, match="unauthorized"):
        PolicyClient("127.0.0.1", token_server.port)
    with pytest.raises(ServerError, match="unauthorized"):
        PolicyClient("127.0.0.1", token_server.port, token="not-the-token-at-all")
    ws = raw(token_server.port)
    for _ in range(5):
        assert ask(ws, {"type": "hello", "token": "x" * 20})["code"] == "unauthorized"
    with pytest.raises(ConnectionClosed):
        ws.recv(timeout=30)
    with PolicyClient("127.0.0.1", token_server.port, token=TOKEN) as pc:
        assert pc.spec().kind == "diffusion-policy"


def test_a_second_client_is_refused(server):
    with PolicyClient("127.0.0.1", server.port) as first:
        with pytest.raises(ServerError, match="busy"):
            PolicyClient("127.0.0.1", server.port)
        assert first.act(first.example_observation()).shape == (4, 3)  # the first is unaffected
    with PolicyClient("127.0.0.1", server.port) as again:  # the slot is free after a close
        assert again.act(again.example_observation()).shape == (4, 3)


def test_no_hello_times_out(bundle_dir):
    srv = PolicyServer(bundles.load(bundle_dir), port=0, auth_timeout=0.3)
    srv.start()
    try:
        ws = raw(srv.port)
        assert msgpack.unpackb(ws.recv(timeout=30))["code"] == "not_authenticated"
        with pytest.raises(ConnectionClosed):
            ws.recv(timeout=30)
    finally:
        srv.stop()


def test_security_defaults(bundle_dir, capsys):
    check_bind("127.0.0.1", None)
    check_bind("localhost", None)
    check_bind("::1", None)
    for host in ("0.0.0.0", "192.168.1.20", "::", "robot.lab"):
        with pytest.raises(ValueError, match="without a token"):
            check_bind(host, None)
        check_bind(host, TOKEN)
    with pytest.raises(ValueError, match="at least 16"):
        check_bind("0.0.0.0", "short")
    with pytest.raises(ValueError, match="without a token"):
        PolicyServer(bundles.load(bundle_dir), host="0.0.0.0", port=0)
    assert serve_main([str(bundle_dir), "--host", "0.0.0.0", "--port", "0"]) == 2
    assert "without a token" in capsys.readouterr().err
    assert serve_main([str(bundle_dir.parent / "missing"), "--port", "0"]) == 2
    assert "is not a folder" in capsys.readouterr().err


@pytest.mark.slow
def test_the_vitas_serve_command(bundle_dir):
    """`vitas serve BUNDLE --port P` in its own process: a client acts; Ctrl-C exits 130."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "vitas.cli", "serve", str(bundle_dir), "--port", str(port),
                             "--num-inference-steps", "2"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "OMP_NUM_THREADS": "1"},
                            # a shell's background job inherits SIGINT ignored, and Python then
                            # never turns Ctrl-C into KeyboardInterrupt: give the server the default
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # noqa: PLW1509
    try:
        while True:  # no time limit: a slow machine only waits longer; a crash ends the loop
            try:
                pc = PolicyClient("127.0.0.1", port)
                break
            except OSError:
                assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
                time.sleep(0.2)
        with pc:
            assert pc.act(pc.example_observation()).shape == (4, 3)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    err = proc.stderr.read().decode()
    assert proc.returncode == 130, err[-2000:]
    assert f"ws://127.0.0.1:{port}" in err and "interrupted" in err
    assert "policy warmed up in" in err  # before the first robot request
    assert f"(sampler runtime: {'onnx' if onnx_step.available() else 'trace'})" in err, err[-2000:]


def test_warm_up_leaves_the_policy_as_loaded(bundle_dir):
    """`vitas serve` warms the sampler up before serving: afterwards the policy acts exactly as
    a freshly loaded one with the same seed (history cleared, sampler generator restored)."""
    rng = np.random.default_rng(2)
    warm, fresh = bundles.load(bundle_dir, seed=3), bundles.load(bundle_dir, seed=3)
    frames = [random_obs(warm.spec, rng) for _ in range(3)]
    assert warm.warm_up() > 0
    for f in frames:
        np.testing.assert_array_equal(warm.act(f), fresh.act(f))
    eager = bundles.load(bundle_dir, seed=3, runtime="eager")  # the runtime: same actions
    ref = bundles.load(bundle_dir, seed=3)
    for f in frames:
        np.testing.assert_allclose(eager.act(f), ref.act(f), atol=1e-4, rtol=0)
    assert eager.policy.last_sampler_runtime == "eager"


@pytest.mark.slow
def test_1000_requests_lose_nothing(server):
    rng = np.random.default_rng(3)
    before = server.requests
    ws = raw(server.port)
    assert ask(ws, {"type": "hello"})["type"] == "hello"
    spec = server.spec
    for i in range(1000):
        r = ask(ws, {"type": "act", "id": i, "obs": wire_obs(random_obs(spec, rng))})
        assert r["type"] == "action" and r["id"] == i
        a = np.frombuffer(r["action"]["data"], np.float32)
        assert a.size == 12 and np.isfinite(a).all()
    assert server.requests - before == 1000
    ws.close()


def test_closed_loop_real16_through_the_server(tmp_path, torch_threads):
    """insertion-easy with the real 16x16 sensor driven through client + server, action chunks
    executed as in eval-il: the same observations and actions as the in-process policy."""
    torch_threads(1)
    env = envs.make("insertion-easy", tactile_model="real16")
    o, _ = env.reset(seed=0)
    shapes = PolicyShapes(action_dim=int(env.action_space.shape[0]), image_size=o["rgb"].shape[0],
                          tactile=tuple(o["tactile"].shape), tactile_channels=1,
                          proprio_dim=int(o["proprio"].shape[0]))
    policy = tiny_policy(shapes)
    bundle = bundles.save_diffusion_bundle(policy, tmp_path / "b")

    def episode(act_fn, seed=11, steps=20):
        obs, _ = env.reset(seed=seed)
        seen, acts, t = [], [], 0
        while t < steps:
            frame = {k: obs[k] for k in policy.obs_keys}
            seen.append(frame)
            for a in act_fn(frame):
                acts.append(a)
                obs, *_ = env.step(a)
                t += 1
                if t >= steps:
                    break
        return seen, acts

    srv = PolicyServer(bundles.load(bundle), port=0)
    srv.start()
    try:
        with PolicyClient("127.0.0.1", srv.port) as pc:
            pc.reset(seed=4)
            seen, remote = episode(pc.act)
    finally:
        srv.stop()
    gen = torch.Generator().manual_seed(4)
    hist: deque = deque(maxlen=policy.config.n_obs_steps)

    def in_process(frame):
        if not hist:
            hist.extend([frame] * policy.config.n_obs_steps)
        else:
            hist.append(frame)
        batch = {k: torch.from_numpy(np.stack([h[k] for h in hist]))[None] for k in policy.obs_keys}
        return np.clip(policy.predict_action(batch, generator=gen)[0].numpy(), -1, 1)

    seen_ref, local = episode(in_process)
    env.close()
    assert len(remote) == len(local) == 20
    for a, b in zip(seen, seen_ref):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    np.testing.assert_array_equal(np.stack(remote), np.stack(local))
