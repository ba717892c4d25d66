"""insertion / insertion-noisy = M3L's Insertion (vitas.envs.insertion_m3l): known answers for the
action map, reward, success, grasp and hole geometry; the expert; options; seeding; and
insertion-easy (the main job, vitas.envs.insertion) left exactly as it was."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

import vitas  # noqa: F401
import vitas.envs as E
from vitas.envs import insertion as classic
from vitas.envs import insertion_m3l as M


@pytest.fixture(scope="module")
def env():
    e = E.make("insertion", render_camera=False)
    yield e
    e.close()


def _peg_geom(u) -> int:
    name = f"{u.peg_shape}_{u.holder}_peg_{u.peg_shape}"
    return int(u.model.geom(name).id)


# ---------------------------------------------------------------- action -> setpoint
def test_action_map_corners_and_centre():
    np.testing.assert_allclose(M.action_to_setpoint([-1, -1, -1]), [-0.2, -0.2, -0.12])
    np.testing.assert_allclose(M.action_to_setpoint([1, 1, 1]), [0.2, 0.2, 0.3])
    np.testing.assert_allclose(M.action_to_setpoint([1, -1, 1]), [0.2, -0.2, 0.3])
    np.testing.assert_allclose(M.action_to_setpoint([0, 0, 0]), [0.0, 0.0, 0.09])
    np.testing.assert_allclose(M.action_to_setpoint([5, -7, 2]), [0.2, -0.2, 0.3])  # clipped
    sp = np.array([0.03, -0.05, -0.11])
    np.testing.assert_allclose(M.action_to_setpoint(M.setpoint_to_action(sp)), sp, atol=1e-7)


def test_setpoint_is_absolute(env):
    u = env.unwrapped
    env.reset(seed=0)
    a = np.array([0.3, -0.4, 0.1], np.float32)
    env.step(a)
    first = u.setpoint()
    pos_after_first = u.gripper_pos()
    env.step(a)  # the same action again: the same setpoint, whatever the gripper did meanwhile
    np.testing.assert_array_equal(u.setpoint(), first)
    np.testing.assert_allclose(first, M.action_to_setpoint(a))
    assert not np.allclose(u.gripper_pos(), pos_after_first)  # it moved: the servo is no delta


# ---------------------------------------------------------------- reward, success, d
def test_non_success_reward_is_minus_log_of_distance(env):
    u = env.unwrapped
    env.reset(seed=1)
    for a in ([0, 0, 0], [0.5, -0.5, -1], [-1, 1, 1]):
        _, reward, term, _, info = env.step(np.array(a, np.float32))
        d = float(
            np.linalg.norm(
                u.data.qpos[u._obj_qadr[u.peg_shape, u.holder] :][:3]
                - [u._hole[0], u._hole[1], 0.0]
            )
        )
        assert not term and not info["is_success"] and d > M.SUCCESS_DIST
        assert info["dist"] == pytest.approx(d, abs=1e-12)
        assert reward == pytest.approx(-math.log(100 * d + 1), rel=1e-12)


def test_dist_is_zero_at_the_inserted_pose(env):
    u = env.unwrapped
    env.reset(seed=2)
    qa = u._obj_qadr[u.peg_shape, u.holder]
    u.data.qpos[qa : qa + 3] = u.target_pos()
    assert u.dist() == 0.0
    assert 0.0 <= u.target_pos()[0] < 0.05 and 0.0 <= u.target_pos()[1] < 0.05
    assert u.target_pos()[2] == 0.0


def test_success_step_replaces_reward_with_1000_and_terminates(env):
    u = env.unwrapped
    _, info = env.reset(seed=3)
    for _ in range(300):
        _, reward, term, trunc, info = env.step(M.scripted_action(env))
        if term or trunc:
            break
    assert term and not trunc and info["is_success"] is True
    assert info["dist"] < M.SUCCESS_DIST and u.dist() == info["dist"]
    assert reward == 1000.0  # replaced, not added
    assert u.object_pos()[2] < M.SUCCESS_DIST  # the peg is down in the hole


def test_success_reward_option_and_truncation():
    e = E.make("insertion", render_camera=False, max_episode_steps=4)
    try:
        e.reset(seed=4)
        for _ in range(4):
            _, _, term, trunc, _ = e.step(np.zeros(3, np.float32))
        assert not term and trunc  # hovering: truncated after max_episode_steps
    finally:
        e.close()
    e = E.make("insertion", render_camera=False, success_reward=7.5)
    try:
        e.reset(seed=4)
        for _ in range(300):
            _, reward, term, trunc, _ = e.step(M.scripted_action(e))
            if term or trunc:
                break
        assert term and reward == 7.5
    finally:
        e.close()


# ---------------------------------------------------------------- grasp and hole geometry
def _contacts(u, peg: int, walls: list[int], offset) -> dict[int, float]:
    """Deepest contact per wall index with the object placed upright at target + offset (x, y)."""
    m, d = u.model, u.data
    qa = u._obj_qadr[u.peg_shape, u.holder]
    d.qpos[qa : qa + 3] = u.target_pos() + [offset[0], offset[1], 0.0]
    d.qpos[qa + 3 : qa + 7] = [1, 0, 0, 0]
    mujoco.mj_forward(m, d)
    out: dict[int, float] = {}
    for c in d.contact[: d.ncon]:
        pair = {int(c.geom1), int(c.geom2)}
        if peg in pair and (pair - {peg}).pop() in walls:
            k = walls.index((pair - {peg}).pop())
            out[k] = min(out.get(k, 1.0), float(c.dist))
    return out


@pytest.mark.parametrize("shape", M.PEG_SHAPES)
def test_every_pair_is_held_and_its_hole_has_the_clearance(env, shape):
    u = env.unwrapped
    for holder in M.HOLDERS:
        _, info = env.reset(seed=5, options={"peg_shape": shape, "holder": holder})
        assert (info["peg_shape"], info["holder"]) == (shape, holder)
        rel0 = u.object_pos() - u.gripper_pos()
        assert rel0 == pytest.approx([0, 0, -M.GRIP_HEIGHT], abs=5e-4)  # held at the holder
        raw = u.reader.read_raw(u.data)
        assert raw[0].sum() > 5.0 and raw[3].sum() > 5.0  # both pads squeeze (N)
        hold = M.setpoint_to_action(u.setpoint())  # absolute actions: "no-op" = this setpoint
        for _ in range(50):
            env.step(hold)
        rel = u.object_pos() - u.gripper_pos()
        assert np.abs(rel - rel0).max() < 1e-3, (holder, rel - rel0)  # not slipping
        assert abs(u.object_quat()[0]) > math.cos(math.radians(1.0) / 2)  # not tilting (< 1 deg)
        # hole: centred, the peg is clear of every wall; moved 0.95 c toward a wall still clear;
        # moved 2 c it sinks c into that wall (a peg 2 c wider on that side would not fit)
        c = u.clearance
        peg, walls = _peg_geom(u), u.geom_ids()["walls"]
        assert len(walls) == len(M.PEG_POLYGONS[shape])
        assert _contacts(u, peg, walls, [0.0, 0.0]) == {}
        for k, (n, _) in enumerate(M.wall_planes(shape, c)):
            assert _contacts(u, peg, walls, 0.95 * c * n) == {}
            deep = _contacts(u, peg, walls, 2.0 * c * n)
            assert deep.get(k) == pytest.approx(-c, abs=2e-5), (shape, k, deep)


def test_walls_leave_the_clearance_per_edge_analytically():
    for shape, poly in M.PEG_POLYGONS.items():
        for c in (0.00125, 0.004):
            for n, off in M.wall_planes(shape, c):
                gaps = off - np.asarray(poly) @ n  # every vertex is at least c inside each face
                assert gaps.min() == pytest.approx(c, abs=1e-12)
            for (centre, half_len, yaw), (n, off) in zip(
                M.wall_boxes(shape, c), M.wall_planes(shape, c)
            ):
                # the wall box's inner face is on its plane (the box is outside the hole)
                assert centre @ n - M.WALL_T / 2 == pytest.approx(off, abs=1e-12)
                assert np.cos(yaw) * n[0] + np.sin(yaw) * n[1] == pytest.approx(0.0, abs=1e-12)


def test_shapes_and_holders_match_m3l():
    sizes = {s: np.ptp(np.asarray(p), axis=0) * 1000 for s, p in M.PEG_POLYGONS.items()}
    np.testing.assert_allclose(sizes["square"], [30, 30])
    np.testing.assert_allclose(sizes["triangle"], [30, 15 * math.sqrt(3)])  # side 30
    np.testing.assert_allclose(sizes["horizontal"], [60, 20])
    np.testing.assert_allclose(sizes["vertical"], [20, 50])
    np.testing.assert_allclose(sizes["trapezoidal"], [40, 12.990381], atol=1e-6)
    np.testing.assert_allclose(sizes["rhombus"], [30, 50])
    assert M.HOLDER_GEOMETRY == {
        "holder1": ("cylinder", pytest.approx(0.0173205, abs=1e-7)),
        "holder2": ("box", 0.015),
        "holder3": ("cylinder", 0.0225),
    }
    assert (M.PEG_HEIGHT, M.HOLDER_BOTTOM, M.HOLDER_TOP, M.WALL_HEIGHT) == (0.03, 0.03, 0.06, 0.026)
    assert (M.TIMESTEP, M.FRAME_SKIP) == (0.002, 3)


# ---------------------------------------------------------------- expert
def _expert_wins(env, seeds) -> int:
    wins = 0
    for seed in seeds:
        env.reset(seed=seed)
        for _ in range(300):
            _, _, term, trunc, _ = env.step(M.scripted_action(env))
            if term or trunc:
                break
        wins += bool(term)
    return wins


def test_scripted_expert_solves_most_episodes(env):
    assert _expert_wins(env, range(10)) >= 9


@pytest.mark.slow
def test_scripted_expert_many_seeds(env):
    assert _expert_wins(env, range(100, 200)) >= 95


# ---------------------------------------------------------------- options, seeding, obs
@pytest.mark.parametrize(
    "option, value",
    [
        ("peg_shapes", ("square", "circle")),
        ("peg_shapes", ()),
        ("peg_shapes", 3),
        ("peg_shapes", [["square"]]),
        ("holders", ("holder4",)),
        ("holders", "holder1,holder1"),
        ("clearance", -0.001),
        ("clearance", "wide"),
        ("hole_range", 0.5),
        ("start_range", -0.1),
        ("success_reward", float("nan")),
        ("success_reward", True),
        ("tactile_model", "pad64"),
        ("max_episode_steps", 0),
        ("image_size", 8),
    ],
)
def test_bad_options(option, value):
    with pytest.raises(ValueError, match=option):
        E.make("insertion", **{option: value})


def test_option_string_forms_and_resampling():
    e = E.make("insertion", peg_shapes="square, rhombus", holders="holder2", render_camera=False)
    try:
        u = e.unwrapped
        assert u.peg_shapes == ("square", "rhombus") and u.holders == ("holder2",)
        seen, holes, starts = set(), [], []
        for seed in range(12):
            _, info = e.reset(seed=seed)
            seen.add((info["peg_shape"], info["holder"]))
            holes.append(u.target_pos()[:2])
            starts.append(u.gripper_pos())
        assert seen == {("square", "holder2"), ("rhombus", "holder2")}
        holes, starts = np.array(holes), np.array(starts)
        assert holes.min() >= 0.0 and holes.max() < 0.05 and holes.std(axis=0).min() > 0.005
        assert np.abs(starts[:, :2]).max() <= 0.1 and starts[:, :2].std(axis=0).min() > 0.02
        assert np.abs(starts[:, 2] - M.CRUISE_HEIGHT).max() < 0.01  # cruise height (servo sag)
    finally:
        e.close()


def test_seeded_resets_are_deterministic():
    a, b = E.make("insertion"), E.make("insertion")
    try:
        for e in (a, b):
            e.action_space.seed(9)
        oa, ia = a.reset(seed=11)
        ob, ib = b.reset(seed=11)
        assert ia == ib
        for _ in range(5):
            act = a.action_space.sample()
            assert np.array_equal(act, b.action_space.sample())
            ra, rb = a.step(act), b.step(act)
            oa, ob = ra[0], rb[0]
            assert ra[1:4] == rb[1:4]
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
        oa2, _ = a.reset(seed=11)
        ob2, _ = b.reset(seed=11)
        for k in oa2:
            np.testing.assert_array_equal(oa2[k], ob2[k])
    finally:
        a.close()
        b.close()


def test_observation_matches_its_space_and_the_state():
    e = E.make("insertion")
    try:
        obs, _ = e.reset(seed=0)
        u = e.unwrapped
        assert e.observation_space.contains(obs)
        assert obs["rgb"].shape == (64, 64, 3) and obs["rgb"].dtype == np.uint8
        assert obs["rgb"].std() > 5  # a real picture
        assert obs["tactile"].shape == (6, 32, 32) and obs["tactile"].dtype == np.float32
        assert obs["proprio"].shape == (4,) and obs["proprio"].dtype == np.float32
        width = 2 * M.HOLDER_GEOMETRY[u.holder][1]
        np.testing.assert_allclose(obs["proprio"][:3], u.gripper_pos(), atol=1e-6)
        assert width - 0.004 < obs["proprio"][3] < width  # pads on the holder, sunk ~1.5 mm each
        scale = u.tactile_scale  # a firm grasp in pad32's unit
        assert obs["tactile"][0].max() > 0.3 * scale and obs["tactile"][3].max() > 0.3 * scale
        raw = u.reader.read_raw(u.data)  # the pads carry the object: shear along pad y (up)
        assert raw[2].sum() + raw[5].sum() == pytest.approx(-u.object_mass() * 9.81, abs=0.02)
        renderer, model = u._renderer, u.model
        e.reset(seed=1)
        assert u._renderer is renderer and u.model is model  # reset re-creates nothing
        assert e.observation_space.contains(e.step(e.action_space.sample())[0])
        np.testing.assert_array_equal(e.render(), e.unwrapped.render())
        # take the object away: no contact, zero touch
        qa = u._obj_qadr[u.peg_shape, u.holder]
        u.data.qpos[qa : qa + 3] = [1.0, 1.0, 1.0]
        mujoco.mj_forward(u.model, u.data)
        assert not u.reader.read(u.data).any()
    finally:
        e.close()


def test_real16_option():
    e = E.make("insertion", tactile_model="real16", render_camera=False)
    try:
        obs, _ = e.reset(seed=0)
        assert obs["tactile"].shape == (2, 16, 16) and e.observation_space.contains(obs)
        assert obs["tactile"].min() >= 0.0 and 0.0 < obs["tactile"].max() <= 1.0
    finally:
        e.close()


def test_noisy_variant_is_m3l_with_noise_and_seeded():
    assert E.task_info("insertion-noisy").defaults == {
        **E.task_info("insertion").defaults,
        "noise": 0.3,
    }
    a = E.make("insertion-noisy", render_camera=False)
    b = E.make("insertion", render_camera=False)
    try:
        oa, _ = a.reset(seed=5)
        ob, _ = b.reset(seed=5)
        scale = a.get_wrapper_attr("tactile_scale")  # sigma = level x a firm grasp's reading
        assert (oa["tactile"] - ob["tactile"]).std() == pytest.approx(0.3 * scale, rel=0.05)
        oa2, _ = a.reset(seed=5)
        np.testing.assert_array_equal(oa["tactile"], oa2["tactile"])
        np.testing.assert_array_equal(oa["proprio"], ob["proprio"])  # proprio is not noised
    finally:
        a.close()
        b.close()


# ---------------------------------------------------------------- the old tasks
EASY_TODAY = {
    "image_size": 32,  # 64 until 2026-12-21 (the main job's camera, docs/training.md)
    "noise": 0.0,
    "render_camera": True,
    "max_episode_steps": 120,
    "peg_shapes": ("box",),
    "tactile_model": "pad32",
    "tactile_size": 16,  # 32 until 2026-12-22 (the main job's touch, docs/training.md)
    "holder_range": 0.015,
    "clearance": 0.004,
    "start_height": 0.02,
    "success_bonus": 10.0,
}
CLASSIC_TODAY = {
    "image_size": 64,
    "noise": 0.0,
    "render_camera": True,
    "max_episode_steps": 300,
    "peg_shapes": "all",
    "tactile_model": "pad32",
    "tactile_size": 32,
    "holder_range": 0.05,
    "clearance": 0.0015,
    "start_height": 0.05,
    "success_bonus": 10.0,
}


def test_classic_and_easy_registrations_are_unchanged():
    easy, cls = E.task_info("insertion-easy"), E.task_info("insertion-classic")
    assert easy.factory == cls.factory == "vitas.envs.insertion:make_insertion"
    assert easy.defaults == EASY_TODAY and cls.defaults == CLASSIC_TODAY
    assert E.task_info("insertion").factory == "vitas.envs.insertion_m3l:make_insertion_m3l"


def test_insertion_easy_rollout_is_the_old_module():
    """insertion-easy (the main training job) observes and rewards exactly what the unchanged
    module gives with today's options, on a seeded rollout of expert and random actions."""
    a, b = E.make("insertion-easy"), classic.make_insertion(**EASY_TODAY)
    try:
        assert type(a.unwrapped) is classic.InsertionEnv
        a.action_space.seed(3)
        for o1, o2 in zip(a.reset(seed=21), b.reset(seed=21)):
            assert o1.keys() == o2.keys()
            for k in o1:
                np.testing.assert_array_equal(o1[k], o2[k])
        for t in range(60):
            act = classic.scripted_action(a) if t % 2 else a.action_space.sample()
            ra, rb = a.step(act), b.step(act)
            assert ra[1:4] == rb[1:4] and ra[4] == rb[4]
            for k in ra[0]:
                np.testing.assert_array_equal(ra[0][k], rb[0][k])
            if ra[2] or ra[3]:
                break
    finally:
        a.close()
        b.close()
