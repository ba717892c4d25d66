"""mobile-catch (vitas.envs.mobile_catch, Catch It!'s Mobile Catch on MuJoCo): the observation
contract and determinism, the throw (Catch It!'s distribution, ballistic flight checked against
p0 + v0 t + g t^2 / 2), the reward in the tracking stage, the scripted catcher on many seeds with
the success flag checked against the contacts, the tactile canvas (zero without contact, lit
exactly on the pads that touch the object) and the option errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

import vitas  # noqa: F401  (offscreen GL before mujoco)
import vitas.envs as E
from vitas.envs import mobile_catch as MC
from vitas.envs import mobile_catch_scene as S
from vitas.envs.wrappers import ObservationNoise

G = -9.81
H = MC.TIMESTEP


@pytest.fixture(scope="module")
def env():
    e = E.make("mobile-catch", render_camera=False)
    yield e
    e.close()


def _contact_bodies(e) -> list[str]:
    """Names of the bodies the object touches now, read from MuJoCo's contact list."""
    d, m, og = e.data, e.model, e.object_geom()
    out = []
    for i in range(d.ncon):
        c = d.contact[i]
        if og in (c.geom1, c.geom2):
            other = c.geom2 if c.geom1 == og else c.geom1
            out.append(m.body(m.geom_bodyid[other]).name)
    return out


def _pads_touching(e, min_force: float = 0.0) -> set[str]:
    """Pads whose geom touches the object with a normal force > min_force (N), from MuJoCo's
    contacts (``mj_contactForce``)."""
    import mujoco

    d, m, og = e.data, e.model, e.object_geom()
    f = np.zeros(6)
    names = set()
    for i in range(d.ncon):
        c = d.contact[i]
        if og in (c.geom1, c.geom2):
            name = m.geom(c.geom2 if c.geom1 == og else c.geom1).name
            mujoco.mj_contactForce(m, d, i, f)
            if name.endswith("_pad") and f[0] > min_force:
                names.add(name[: -len("_pad")])
    return names


# ------------------------------------------------------------------------- registry, contract
def test_registered_with_its_defaults():
    info = E.task_info("mobile-catch")
    assert info.family == "mujoco" and info.expert is None
    assert info.defaults == MC.DEFAULTS
    assert info.defaults["max_episode_steps"] == 63  # Catch It!: 2.5 s of 40 ms steps


def test_walk_shapes_dtypes_space_and_determinism():
    env = E.make("mobile-catch")  # with the camera
    try:
        assert env.action_space.shape == (12,) and env.action_space.dtype == np.float32
        assert env.get_wrapper_attr("tactile_channels") == 3
        assert 0.1 < env.get_wrapper_attr("tactile_scale") < 2.0
        runs = []
        for _ in range(2):
            obs, info = env.reset(seed=7)
            rng = np.random.default_rng(7)
            frames = [obs]
            assert isinstance(info["is_success"], bool) and not info["is_success"]
            for _ in range(30):
                obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 12).astype(np.float32))
                assert env.observation_space.contains(obs)
                assert isinstance(r, float) and math.isfinite(r)
                assert isinstance(info["is_success"], bool)
                frames.append(obs)
                if term or trunc:
                    break
            runs.append(frames)
        o = runs[0][0]
        assert o["rgb"].shape == (64, 64, 3) and o["rgb"].dtype == np.uint8 and o["rgb"].any()
        assert o["tactile"].shape == (3, 32, 32) and o["tactile"].dtype == np.float32
        assert o["proprio"].shape == (32,) and o["proprio"].dtype == np.float32
        assert len(runs[0]) == len(runs[1])
        for a, b in zip(*runs):
            for k in a:
                np.testing.assert_array_equal(a[k], b[k])
    finally:
        env.close()


def test_proprio_layout(env):
    obs, _ = env.reset(seed=1)
    e = env.unwrapped
    p = obs["proprio"]
    arm_base = e.data.xpos[e.model.body("arm_base").id]
    np.testing.assert_allclose(p[0:2], e.base_pos(), atol=1e-6)
    np.testing.assert_allclose(p[4:7], e.palm_pos() - arm_base, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(p[7:11]), 1.0, atol=1e-5)
    np.testing.assert_allclose(p[14:26], e.data.qpos[e._hand_q], atol=1e-6)
    np.testing.assert_allclose(p[26:29], e.object_pos() - arm_base, atol=1e-6)
    np.testing.assert_allclose(p[29:32], 0.0)  # the object hangs still before the throw
    blind = E.make("mobile-catch", render_camera=False, object_state=False)
    try:
        assert blind.reset(seed=1)[0]["proprio"].shape == (26,)
    finally:
        blind.close()


# ----------------------------------------------------------------------------------- the throw
def test_throw_follows_catch_its_distribution(env):
    for seed in range(40):
        env.reset(seed=seed)
        th = env.unwrapped.throw
        x, y, z = th["pos"]
        vx, vy, vz = th["vel"]
        assert -0.5 <= x <= 0.5 and 2.2 <= y <= 2.5 and 0.7 <= z <= 1.6
        assert 0.5 <= th["static_time"] <= 0.75
        speed = math.hypot(vx, vy + (0.4 if y > 2.25 else 0.0))
        assert 1.0 <= speed <= 2.0 and vy < 0
        assert 2.0 <= vz - (1.0 if z < 1.0 else 0.0) <= 2.5
        assert env.unwrapped.object_shape in S.OBJECT_SHAPES
        assert 0.035 <= env.unwrapped.object_mass() <= 0.075


@pytest.mark.parametrize("seed", [0, 3, 11])
def test_throw_is_ballistic(env, seed):
    """After the release the object's centre is p0 + v0 t + g t^2 / 2 (gravity only, no drag)
    up to the integrator's g h t / 2 (semi-implicit Euler: exactly p0 + v0 t + g h^2 k(k+1)/2
    after k physics steps), until anything touches it."""
    e = env.unwrapped
    np.testing.assert_allclose(e.model.opt.gravity, [0.0, 0.0, G])
    env.reset(seed=seed)
    p0, v0 = e.throw["pos"].copy(), e.throw["vel"].copy()
    start = e.object_pos()
    checked = 0
    for _ in range(40):
        _, _, term, _, info = env.step(np.zeros(12, np.float32))
        assert not term
        if not info["released"]:
            np.testing.assert_allclose(e.object_pos(), start)  # hangs still before the throw
            continue
        t = e.env_time - e.throw["release_time"]
        k = round(t / H)
        exact = p0 + v0 * t + np.array([0.0, 0.0, G * H * H * k * (k + 1) / 2])
        cont = p0 + v0 * t + np.array([0.0, 0.0, 0.5 * G * t * t])
        assert not _contact_bodies(e)
        np.testing.assert_allclose(e.object_pos(), exact, atol=1e-9)
        assert np.linalg.norm(e.object_pos() - cont) <= 0.5 * abs(G) * H * t + 1e-9
        checked += 1
        if t > 0.3:
            break
    assert checked >= 5


def test_tracking_reward_is_catch_its(env):
    """Zero actions in flight (tracking stage): r = 10 (d_prev - d) + |cos(v_object, palm
    normal)| (the hand action penalty is 0); before the throw nothing moves: r = 0."""
    e = env.unwrapped
    env.reset(seed=5)
    d_prev = np.linalg.norm(e.palm_pos() - e.object_pos())
    seen = 0
    for _ in range(30):
        _, r, term, _, info = env.step(np.zeros(12, np.float32))
        d = np.linalg.norm(e.palm_pos() - e.object_pos())
        v = e.object_vel()
        expected = 10.0 * (d_prev - d)
        if np.linalg.norm(v) > 0:
            expected += abs(v @ e.palm_normal()) / np.linalg.norm(v)
        assert info["stage"] == "tracking" and not term
        assert r == pytest.approx(expected, abs=1e-9)
        seen += info["released"]
        d_prev = d
        if seen > 5:
            break
    assert seen > 5


# ------------------------------------------------------------------------------- solvability
def test_scripted_catcher_catches_most_throws_and_flags_match_contacts(env):
    e = env.unwrapped
    n, caught = 24, 0
    for seed in range(n):
        env.reset(seed=seed)
        streak = 0
        for _ in range(MC.MAX_STEPS):
            _, _, term, trunc, info = env.step(MC.scripted_action(env))
            bodies = _contact_bodies(e)
            hand = [b for b in bodies if b.startswith("hand_")]
            other = [b for b in bodies if not b.startswith("hand_")]
            if other:  # the object touched something else than the hand: the episode failed
                assert term
            if term:  # ... or it left the hand's range (Catch It!'s grasping-stage rule)
                assert other or info["stage"] == "grasping"
            streak = streak + 1 if hand and not other and not term else 0
            assert info["held_steps"] == streak
            assert info["is_success"] == (streak >= MC.HOLD_STEPS and not term)
            if term or trunc:
                break
        if info["is_success"]:
            caught += 1
            assert trunc and not term
            assert np.linalg.norm(e.object_pos() - e.palm_pos()) < 0.15
            assert e.object_pos()[2] > 0.5  # in the hand, far above the floor
    assert caught >= 0.65 * n, f"scripted catcher: {caught}/{n}"


@pytest.mark.slow
def test_scripted_catcher_on_a_hundred_seeds(env):
    """docs/envs.md's figure: 90/100 on seeds 1000-1099 (every shape caught at least 60%)."""
    caught: dict[str, list[bool]] = {}
    for seed in range(1000, 1100):
        env.reset(seed=seed)
        for _ in range(MC.MAX_STEPS):
            _, _, term, trunc, info = env.step(MC.scripted_action(env))
            if term or trunc:
                break
        caught.setdefault(env.unwrapped.object_shape, []).append(info["is_success"])
    total = sum(sum(v) for v in caught.values())
    assert total >= 80, caught
    assert all(np.mean(v) >= 0.6 for v in caught.values()), caught


def test_random_actions_rarely_catch(env):
    rng = np.random.default_rng(0)
    wins = 0
    for seed in range(8):
        env.reset(seed=100 + seed)
        for _ in range(MC.MAX_STEPS):
            _, _, term, trunc, info = env.step(rng.uniform(-1, 1, 12).astype(np.float32))
            if term or trunc:
                break
        wins += info["is_success"]
    assert wins <= 2


# ------------------------------------------------------------------------------------- touch
def test_canvas_layout_is_fixed_and_documented():
    assert len(S.PAD_NAMES) == 17 and S.PAD_NAMES[-1] == "palm"
    cells = set()
    for name in S.PAD_NAMES:
        r0, c0 = S.TACTILE_BLOCKS[name]
        assert 0 <= r0 <= 29 and 0 <= c0 <= 29
        block = {(r0 + i, c0 + j) for i in range(3) for j in range(3)}
        assert not block & cells
        cells |= block
    absent = {f"{f}_middle" for f in ("index", "middle", "ring", "pinky")}
    assert absent.isdisjoint(S.PAD_NAMES) and absent <= set(S.TACTILE_BLOCKS)


def test_touch_zero_without_contact_and_lit_on_the_segments_that_hold(env):
    e = env.unwrapped
    obs, _ = env.reset(seed=0)
    assert not obs["tactile"].any()
    mask = np.zeros((32, 32), bool)
    for name in S.PAD_NAMES:
        r0, c0 = S.TACTILE_BLOCKS[name]
        mask[r0 : r0 + 3, c0 : c0 + 3] = True
    held_frames = 0
    for seed in range(6):
        obs, _ = env.reset(seed=seed)
        for _ in range(MC.MAX_STEPS):
            obs, _, term, trunc, info = env.step(MC.scripted_action(env))
            tac = obs["tactile"]
            assert not tac[:, ~mask].any()  # outside the 17 blocks: always zero
            if not _contact_bodies(e):
                assert not tac.any()
            if info["held_steps"] >= 3:  # held: the pads pressed by the object light, no other
                touching, pressed = _pads_touching(e), _pads_touching(e, min_force=1e-3)
                lit = set()
                for name in S.PAD_NAMES:
                    r0, c0 = S.TACTILE_BLOCKS[name]
                    block = tac[:, r0 : r0 + 3, c0 : c0 + 3]
                    if block.any():
                        lit.add(name)
                        assert (block[0] >= 0).all()  # normal force is compressive
                assert pressed <= lit <= touching, (seed, pressed, lit, touching)
                held_frames += bool(pressed)
            if term or trunc:
                break
    assert held_frames > 10


# ------------------------------------------------------------------------------------ options
@pytest.mark.parametrize(
    "options, word",
    [
        ({"image_size": 8}, "image_size"),
        ({"noise": 2.0}, "noise"),
        ({"render_camera": "yes"}, "render_camera"),
        ({"max_episode_steps": 0}, "max_episode_steps"),
        ({"objects": "cube"}, "objects"),
        ({"objects": ()}, "objects"),
        ({"object_state": 1}, "object_state"),
        ({"hold_steps": 0}, "hold_steps"),
        ({"hold_steps": 2.5}, "hold_steps"),
        ({"gravity": 1.0}, "gravity"),
    ],
)
def test_bad_options_name_the_option(options, word):
    with pytest.raises(ValueError, match=word):
        E.make("mobile-catch", **{"render_camera": False, **options})


def test_bad_reset_options_and_actions(env):
    with pytest.raises(ValueError, match="object"):
        env.reset(seed=0, options={"object": "cube"})
    with pytest.raises(ValueError, match="reset options"):
        env.reset(seed=0, options={"speed": 3})
    env.reset(seed=0, options={"object": "sphere"})
    assert env.unwrapped.object_shape == "sphere"
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(11))


def test_objects_option_and_noise_wrapper():
    env = E.make("mobile-catch", render_camera=False, objects="box,capsule", noise=0.2)
    try:
        assert isinstance(env, ObservationNoise) and env.keys == ("tactile",)
        assert env.tactile_scale == pytest.approx(env.unwrapped.reader.reference_value)
        shapes = set()
        for seed in range(12):
            obs, _ = env.reset(seed=seed)
            shapes.add(env.unwrapped.object_shape)
            assert obs["tactile"].any()  # noise on the (contact-free) canvas
        assert shapes == {"box", "capsule"}
    finally:
        env.close()
