"""Block Spin (vitas.envs.block_spin): contract, determinism, solvability, reward and success
against the simulator state, touch, canvas layout, options."""

from __future__ import annotations

import itertools
import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

import mujoco
import numpy as np
import pytest

import vitas.envs as venvs
from vitas.envs import block_spin as bs
from vitas.envs.wrappers import ObservationNoise

TIPS = ("robot0:S_fftip", "robot0:S_mftip", "robot0:S_rftip", "robot0:S_lftip", "robot0:S_thtip")


@pytest.fixture(scope="module")
def env():
    e = venvs.make("block-spin")
    yield e
    e.close()


def _straight_fingers(e: bs.BlockSpinEnv) -> None:
    """Block far away on the floor, fingers straight and spread apart, settled (1 s)."""
    m, d = e.model, e.data
    e.set_object_pose([1.5, 0.5, 0.03], [1.0, 0.0, 0.0, 0.0])
    tgt = 0.5 * (m.actuator_ctrlrange[:, 0] + m.actuator_ctrlrange[:, 1])
    for i in range(m.nu):
        name = m.actuator(i).name.removeprefix("robot0:A_")
        if name[:2] not in ("TH", "WR") and name[2:] in ("J2", "J1", "J4"):
            tgt[i] = m.actuator_ctrlrange[i, 0]
    d.ctrl[:] = tgt
    mujoco.mj_step(m, d, nstep=500)
    e.set_object_pose([1.5, 0.5, 0.03], [1.0, 0.0, 0.0, 0.0])


def _yaw(q: np.ndarray) -> float:
    """Heading (rad) of the block's body x axis projected on the world xy plane."""
    w, x, y, z = q / np.linalg.norm(q)
    return math.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))


def _source_dtheta(q_prev: np.ndarray, q: np.ndarray, axis: np.ndarray) -> float:
    """The source's angle: a vector normal to the axis, turned by R(q) R(q_prev)^T, projected on
    the plane normal to the axis (here with a fixed normal vector, not a random one)."""
    r_prev, r = np.zeros(9), np.zeros(9)
    mujoco.mju_quat2Mat(r_prev, q_prev / np.linalg.norm(q_prev))
    mujoco.mju_quat2Mat(r, q / np.linalg.norm(q))
    v1 = np.cross(axis, [0.3, 0.5, 0.7])
    v1 /= np.linalg.norm(v1)
    v2 = np.cross(axis, v1)
    v = r.reshape(3, 3) @ r_prev.reshape(3, 3).T @ v1
    return math.atan2(v @ v2, v @ v1)


def _twist_from_matrices(q_prev: np.ndarray, q: np.ndarray, axis: np.ndarray) -> float:
    """Angle about the axis of R(q) R(q_prev)^T: its quaternion's twist (swing-twist split)."""
    r_prev, r, rel = np.zeros(9), np.zeros(9), np.zeros(4)
    mujoco.mju_quat2Mat(r_prev, q_prev / np.linalg.norm(q_prev))
    mujoco.mju_quat2Mat(r, q / np.linalg.norm(q))
    mujoco.mju_mat2Quat(rel, (r.reshape(3, 3) @ r_prev.reshape(3, 3).T).reshape(-1))
    rel *= np.sign(rel[0]) or 1.0
    return 2.0 * math.atan2(float(rel[1:] @ axis), float(rel[0]))


def _expected_reward(e: bs.BlockSpinEnv, dtheta: float) -> tuple[float, dict[str, float]]:
    """The source's reward from the simulator state (mujoco arrays, looked up by name)."""
    m, d = e.model, e.data
    adr = m.jnt_qposadr[m.joint("object:joint").id]
    vadr = m.jnt_dofadr[m.joint("object:joint").id]
    pos = d.qpos[adr : adr + 3]
    tips = np.array([d.site_xpos[m.site(s).id] for s in TIPS])
    dist = np.linalg.norm(tips - pos, axis=1)
    tau, vel = d.actuator_force, d.actuator_velocity
    terms = {
        "spin": float(np.clip(20 * dtheta, -3.14, 3.14)),
        "velocity": -0.1 * float(np.linalg.norm(d.qvel[vadr : vadr + 3])),
        "fingertip": 0.1 * float(np.mean(np.clip(0.1 / (4 * dist + 0.02), 0, 1))),
        "torque": -0.0003 * float(np.sum(tau**2)),
        "work": -0.0003 * float(np.sum(np.abs(tau) * np.abs(vel))),
    }
    return sum(terms.values()), terms


# ------------------------------------------------------------------------------ contract
def test_registered_with_the_contract(env):
    info = venvs.task_info("block-spin")
    assert info.family == "hand" and info.expert is None
    assert info.defaults == {
        "image_size": 64, "noise": 0.0, "render_camera": True,
        "max_episode_steps": 500, "axis": "z", "success_angle": math.pi,
    }  # fmt: skip
    assert env.tactile_channels == 3
    assert env.unwrapped.tactile_scale == pytest.approx(env.unwrapped.reader.reference_value)
    assert 0.1 < env.unwrapped.tactile_scale < 2.0
    sp = env.observation_space
    assert sp["rgb"].shape == (64, 64, 3) and sp["rgb"].dtype == np.uint8
    assert sp["tactile"].shape == (3, 32, 32) and sp["tactile"].dtype == np.float32
    assert sp["proprio"].shape == (68,) and sp["proprio"].dtype == np.float32
    assert env.action_space.shape == (20,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)


def test_walk_in_space_and_deterministic_for_a_seed():
    a, b = venvs.make("block-spin"), venvs.make("block-spin")
    try:
        oa, ia = a.reset(seed=5)
        ob, _ = b.reset(seed=5)
        rng = np.random.default_rng(0)
        for t in range(12):
            for o in (oa, ob):
                assert a.observation_space.contains(o)
            assert isinstance(ia["is_success"], bool)
            for k in oa:
                np.testing.assert_array_equal(oa[k], ob[k])
            act = rng.uniform(-1, 1, 20)
            oa, ra, ta, tra, ia = a.step(act)
            ob, rb, tb, trb, _ = b.step(act)
            assert ra == rb and (ta, tra) == (tb, trb)
            assert isinstance(ra, float) and np.isfinite(ra)
        # proprio = joint positions, joint velocities, targets (the targets move with the actions)
        u = a.unwrapped
        p = oa["proprio"]
        np.testing.assert_allclose(p[:24], u.data.qpos[u._qpos_idx], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(p[48:], u.targets, rtol=1e-6, atol=1e-6)
        # another seed gives another start
        b.reset(seed=6)
        assert not np.array_equal(a.unwrapped.start_position, b.unwrapped.start_position)
    finally:
        a.close()
        b.close()


def test_relative_control_and_episode_length():
    e = venvs.make("block-spin", max_episode_steps=3, render_camera=False)
    try:
        obs, _ = e.reset(seed=0)
        assert not obs["rgb"].any()
        u = e.unwrapped
        t0 = u.targets
        lo, hi = u.model.actuator_ctrlrange.T
        np.testing.assert_allclose(t0, 0.5 * (lo + hi))
        a = np.full(20, 1.0)
        *_, trunc, _ = e.step(a)
        expect = np.clip(t0 + 0.2 * 0.8 * a, lo, hi)  # a_avg = 0.8 a + 0.2 * 0
        np.testing.assert_allclose(u.targets, expect)
        np.testing.assert_allclose(u.data.ctrl, expect)
        assert not trunc
        _, _, _, trunc, _ = e.step(a)
        assert not trunc
        *_, trunc, _ = e.step(a)
        assert trunc
        # action_for_targets reaches a reachable target in one step
        e.reset(seed=0)
        goal = u.targets + 0.05
        e.step(u.action_for_targets(goal))
        np.testing.assert_allclose(u.targets, np.clip(goal, lo, hi), atol=1e-9)
        with pytest.raises(ValueError, match="shape"):
            e.step(np.zeros(19))
    finally:
        e.close()


# ------------------------------------------------------------------------------ solvability
@pytest.mark.parametrize("seed", [0, 3, 7])
def test_scripted_gait_spins_the_block_and_reward_matches_state(seed):
    e = venvs.make("block-spin", render_camera=False, success_angle=1.0)
    try:
        u = e.unwrapped
        _, info = e.reset(seed=seed)
        axis = np.array([0.0, 0.0, 1.0])
        q_prev = u.object_pose()[3:]
        q0 = q_prev.copy()
        yaw_prev = _yaw(q_prev)
        unwrapped_yaw, net, h_prev = 0.0, 0.0, 0.0
        for _ in range(120):
            _, r, term, _, info = e.step(bs.scripted_action(e))
            q = u.object_pose()[3:]
            assert info["dtheta"] == pytest.approx(_twist_from_matrices(q_prev, q, axis), abs=1e-7)
            # the source's projection agrees up to the off-axis part of the step's rotation
            assert info["dtheta"] == pytest.approx(_source_dtheta(q_prev, q, axis), abs=0.03)
            want, terms = _expected_reward(u, info["dtheta"])
            for k, v in terms.items():
                assert info["reward_terms"][k] == pytest.approx(v, rel=1e-9, abs=1e-12), k
            assert r == pytest.approx(want, rel=1e-9, abs=1e-12)  # not fallen: no penalty
            assert not term and not info["fell"] and not info["tilted"]
            y = _yaw(q)
            unwrapped_yaw += (y - yaw_prev + math.pi) % (2 * math.pi) - math.pi
            h = _twist_from_matrices(q0, q, axis)  # net turn since the reset, in (-pi, pi]
            net += (h - h_prev + math.pi) % (2 * math.pi) - math.pi
            yaw_prev, q_prev, h_prev = y, q, h
            assert info["rotation"] == pytest.approx(net, abs=1e-7)
            assert info["is_success"] == (info["rotation"] >= 1.0)
        # positive progress about +z, the same as the heading change of the block
        assert info["rotation"] > 1.0 and info["is_success"]
        assert info["rotation"] == pytest.approx(unwrapped_yaw, rel=0.1, abs=0.1)
    finally:
        e.close()


def test_fall_and_tilt_terminate_with_the_source_penalties():
    e = venvs.make("block-spin", render_camera=False)
    try:
        u = e.unwrapped
        e.reset(seed=1)
        u.set_object_pose([1.5, 0.5, 0.03])  # far from the hand: fell
        _, r, term, trunc, info = e.step(np.zeros(20))
        assert info["fell"] and term and not trunc and not info["is_success"]
        want, _ = _expected_reward(u, info["dtheta"])
        assert r == pytest.approx(want - 50.0, rel=1e-9)
        e.reset(seed=1)
        p = u.start_position
        q = u.object_pose()[3:]
        tilt = np.array([math.cos(0.7 * math.pi / 2), math.sin(0.7 * math.pi / 2), 0.0, 0.0])
        u.set_object_pose(p + [0, 0, 0.01], bs.quat_mul(tilt, q))  # 0.7 pi about x: tilted
        _, r, term, _, info = e.step(np.zeros(20))
        assert info["tilted"] and term and not info["fell"] and not info["is_success"]
        assert r > -10  # no penalty for a tilt
    finally:
        e.close()


def test_rotation_helpers():
    z = np.array([0.0, 0.0, 1.0])
    for ang in (0.3, -1.2, 3.0):
        q = np.array([math.cos(ang / 2), 0, 0, math.sin(ang / 2)])
        assert bs.twist_angle(np.array([1.0, 0, 0, 0]), q, z) == pytest.approx(ang)
        assert bs.twist_angle(np.array([1.0, 0, 0, 0]), -q, z) == pytest.approx(ang)  # q ~ -q
        assert bs.axis_tilt(np.array([1.0, 0, 0, 0]), q, z) == pytest.approx(0.0, abs=1e-7)
    qx = np.array([math.cos(0.4), math.sin(0.4), 0, 0])  # 0.8 rad about x
    assert bs.twist_angle(np.array([1.0, 0, 0, 0]), qx, z) == pytest.approx(0.0, abs=1e-12)
    assert bs.axis_tilt(np.array([1.0, 0, 0, 0]), qx, z) == pytest.approx(0.8)


def test_a_wobble_adds_per_step_angles_but_no_net_turn():
    """Coning (the block's axis circling at 30 deg, the block back where it started): the per-step
    angles of the reward add up to a geometric phase, the net turn (success) stays at zero."""
    z = np.array([0.0, 0.0, 1.0])
    tilt = np.array([math.cos(math.pi / 12), math.sin(math.pi / 12), 0.0, 0.0])  # 30 deg about x

    def qz(a):
        return np.array([math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)])

    qs = [bs.quat_mul(bs.quat_mul(qz(p), tilt), qz(-p)) for p in np.linspace(0, 2 * math.pi, 201)]
    steps = sum(bs.twist_angle(a, b, z) for a, b in itertools.pairwise(qs))
    assert abs(steps) > 0.5  # ~ 2 pi (1 - cos 30 deg) = 0.84 rad of "spin" per cycle
    assert bs.twist_angle(qs[0], qs[-1], z) == pytest.approx(0.0, abs=1e-9)


# ------------------------------------------------------------------------------ touch
def test_touch_zero_without_contact(env):
    u = env.unwrapped
    env.reset(seed=0)
    _straight_fingers(u)
    assert not np.any(u.tactile())


def test_touch_lights_exactly_the_pads_in_contact_when_held(env):
    u = env.unwrapped
    obs, _ = env.reset(seed=2)
    for _ in range(5):
        obs, *_ = env.step(bs.scripted_action(env))
    m, d = u.model, u.data
    block = m.geom("object").id
    pad_geoms = {m.geom(f"{n}_pad").id: n for n in bs.PAD_NAMES}
    force = dict.fromkeys(bs.PAD_NAMES, 0.0)
    f6 = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        pair = {int(c.geom1), int(c.geom2)}
        for g, name in pad_geoms.items():
            if pair == {g, block}:
                mujoco.mj_contactForce(m, d, i, f6)
                force[name] += abs(f6[0])
    touching = {n for n, f in force.items() if f > 1e-6}
    assert "bs_palm" in touching and len(touching) >= 3  # held: palm and fingers
    tac = obs["tactile"]
    for name, (r0, c0) in bs.PAD_BLOCKS.items():
        lit = bool(np.any(tac[:, r0 : r0 + 3, c0 : c0 + 3]))
        assert lit == (name in touching), name
    # nothing outside the 21 blocks
    mask = np.zeros((32, 32), bool)
    for r0, c0 in bs.PAD_BLOCKS.values():
        mask[r0 : r0 + 3, c0 : c0 + 3] = True
    assert not np.any(tac[:, ~mask])
    assert np.all(tac[0] >= 0)  # normal channel (symlog newtons) is compressive


def test_canvas_layout_known_answer():
    assert bs.PAD_BLOCKS["bs_palm"] == (2, 14)
    assert bs.PAD_BLOCKS["bs_lfproximal"] == (8, 2)
    assert bs.PAD_BLOCKS["bs_mfmiddle"] == (14, 14)
    assert bs.PAD_BLOCKS["bs_ffdistal"] == (20, 20)
    assert bs.PAD_BLOCKS["bs_thtip"] == (26, 26)
    assert len(bs.PAD_NAMES) == len(set(bs.PAD_BLOCKS.values())) == 21
    assert [p.name for p in bs.tactile_pads()] == list(bs.PAD_NAMES)
    assert all(p.grid == (3, 3) and p.sensor_model == "pad32" for p in bs.tactile_pads())
    with pytest.raises(ValueError, match="layout"):
        bs.pad_block("bs_ffknuckle")


def test_canvas_pastes_each_pad_grid_into_its_block(env, monkeypatch):
    u = env.unwrapped
    n = len(bs.PAD_NAMES)
    fake = np.arange(1, n * 27 + 1, dtype=np.float32).reshape(n * 3, 3, 3)
    monkeypatch.setattr(u.reader, "read", lambda data: fake)
    tac = u.tactile()
    for k, name in enumerate(bs.PAD_NAMES):
        r0, c0 = bs.PAD_BLOCKS[name]
        np.testing.assert_array_equal(tac[:, r0 : r0 + 3, c0 : c0 + 3], fake[3 * k : 3 * k + 3])
    assert np.count_nonzero(tac) == n * 27


def test_a_contact_on_one_segment_lights_exactly_its_block(env):
    """Press a block face onto the little fingertip's pad only (fingers straight, the block
    offset outward, away from the ring finger)."""
    u = env.unwrapped
    env.reset(seed=0)
    _straight_fingers(u)
    m, d = u.model, u.data
    g = m.geom("bs_lftip_pad").id
    rot = d.geom_xmat[g].reshape(3, 3)  # pad frame: x, y (along the segment), z (normal)
    surface = d.geom_xpos[g] + rot[:, 2] * 0.001  # the pad box's sensing face centre
    half = 0.025
    centre = surface + rot[:, 2] * (half - 0.0005) - rot[:, 0] * 0.018  # 0.5 mm into the pad
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, rot.reshape(-1))
    u.set_object_pose(centre, q)
    tac = u.tactile()
    lit = {name for name, (r0, c0) in bs.PAD_BLOCKS.items()
           if np.any(tac[:, r0 : r0 + 3, c0 : c0 + 3])}  # fmt: skip
    assert lit == {"bs_lftip"}
    r0, c0 = bs.PAD_BLOCKS["bs_lftip"]
    assert (r0, c0) == (26, 2)
    assert tac[0, r0 : r0 + 3, c0 : c0 + 3].max() > 0


# ------------------------------------------------------------------------------ options
def test_noise_option_wraps_observation_noise():
    e = venvs.make("block-spin", noise=0.1, render_camera=False)
    try:
        assert isinstance(e, ObservationNoise)
        assert e.tactile_scale == pytest.approx(e.unwrapped.tactile_scale)
        assert e.keys == ("tactile",)
        o1, _ = e.reset(seed=0)
        assert np.any(o1["tactile"] != 0) and not o1["rgb"].any()
    finally:
        e.close()


@pytest.mark.parametrize(
    "options, needle",
    [
        ({"image_size": 8}, "image_size"),
        ({"noise": 2.0}, "noise"),
        ({"render_camera": "yes"}, "render_camera"),
        ({"max_episode_steps": 0}, "max_episode_steps"),
        ({"axis": "w"}, "axis"),
        ({"axis": 2}, "axis"),
        ({"success_angle": -1.0}, "success_angle"),
        ({"success_angle": float("nan")}, "success_angle"),
        ({"spin_speed": 1.0}, "spin_speed"),
    ],
)
def test_bad_options_name_the_option(options, needle):
    with pytest.raises(ValueError) as exc:
        venvs.make("block-spin", **options)
    assert needle in str(exc.value)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_other_axes_walk(axis):
    e = venvs.make("block-spin", axis=axis, render_camera=False)
    try:
        e.reset(seed=0)
        np.testing.assert_array_equal(e.unwrapped.axis, bs.AXES[axis])
        for _ in range(3):
            obs, r, *_ = e.step(np.zeros(20))
            assert e.observation_space.contains(obs) and np.isfinite(r)
    finally:
        e.close()


# ------------------------------------------------------------------------------ picture
def test_picture_shows_hand_and_block(tmp_path):
    from vitas.envs.show import render_task_png

    out = render_task_png("block-spin", tmp_path / "bs.png", steps=4, seed=0)
    assert out.exists() and out.stat().st_size > 10_000
    e = venvs.make("block-spin")
    try:
        obs, _ = e.reset(seed=0)
        rgb = obs["rgb"].astype(int)
        assert (rgb.sum(-1) > 600).mean() > 0.1  # the white hand
        red, green = rgb[..., 0] - rgb[..., 2], rgb[..., 1] - rgb[..., 2]
        assert ((red > 80) | (green > 80)).mean() > 0.01  # the coloured block faces
    finally:
        e.close()
