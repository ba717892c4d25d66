"""Tactile pads (vitas.envs.tactile): dense footprint, force consistency, zero without contact."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

import vitas  # noqa: F401  (selects the offscreen GL backend before mujoco loads)
from vitas.envs.tactile import (
    PRESSURE_REF,
    PadConfig,
    TactileReader,
    add_pads,
    real16_normalise,
    symlog,
)

G = 9.81
MASS = 1.0
HALF = 0.005  # half size of the pressed box (a quarter of the 2 x 2 cm pad)


def _scene(
    sensor_model: str = "pad32",
    pos=(HALF, HALF),
    lift: float = 0.0002,
    shape: str = "box",
    pad: PadConfig | None = None,
):
    """A pad facing up (+z) at z = 0.1 on a fixed body, and a 1 kg object resting on it."""
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="finger", pos=[0, 0, 0.1])
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.012, 0.012, 0.004], pos=[0, 0, -0.006])
    pads = [pad or PadConfig("p0", "finger", sensor_model=sensor_model)]
    add_pads(spec, pads)
    obj = spec.worldbody.add_body(name="obj", pos=[pos[0], pos[1], 0.1 + HALF + lift])
    obj.add_freejoint()
    if shape == "box":
        obj.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[HALF] * 3, mass=MASS)
    else:  # cylinder lying along x
        obj.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[HALF, HALF, 0],
            mass=MASS,
            quat=[0.7071068, 0, 0.7071068, 0],
        )
    model = spec.compile()
    return model, mujoco.MjData(model), pads


def _settle(model, data, n: int = 300) -> None:
    for _ in range(n):
        mujoco.mj_step(model, data)


def _pad_normal_force(model, data) -> float:
    pad = model.geom("p0_pad").id
    f = np.zeros(6)
    total = 0.0
    for i in range(data.ncon):
        c = data.contact[i]
        if pad in (c.geom[0], c.geom[1]):
            mujoco.mj_contactForce(model, data, i, f)
            total += f[0]
    return total


def _contact_force_on_pad(model, data, pad_name: str = "p0") -> np.ndarray:
    """Independent reference: the net force the contacts apply to the pad geom, in the pad frame
    [3] (summed over ``mj_contactForce``; a contact pushes geom[1] along +normal)."""
    pad = model.geom(f"{pad_name}_pad").id
    total, f = np.zeros(3), np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        if pad in (c.geom[0], c.geom[1]):
            mujoco.mj_contactForce(model, data, i, f)
            world = c.frame.reshape(3, 3).T @ f[:3]  # force on geom[1], world frame
            total += world if c.geom[1] == pad else -world
    return total @ data.geom_xmat[pad].reshape(3, 3)


def _center_of_pressure(model, data, pad_name: str = "p0") -> np.ndarray:
    """Normal-force weighted mean of the pad's contact points, pad frame [2] (origin: the centre
    of the sensing surface)."""
    pad = model.geom(f"{pad_name}_pad").id
    rot = data.geom_xmat[pad].reshape(3, 3)
    origin = data.geom_xpos[pad] + rot[:, 2] * 0.001  # PAD_HALF_THICKNESS above the box centre
    pts, w, f = [], [], np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        if pad in (c.geom[0], c.geom[1]):
            mujoco.mj_contactForce(model, data, i, f)
            pts.append((c.pos - origin) @ rot)
            w.append(f[0])
    return np.average(np.array(pts), axis=0, weights=w)[:2]


# An asymmetric pad (16 rows along its y, 24 columns along its x; 24 x 16 mm, 1 mm taxels) and an
# asymmetric, off-centre box (6.2 x 2.8 mm): transposed layouts or swapped axes cannot pass.
ASYM_HALF, ASYM_RES = (0.012, 0.008), (16, 24)
OBJ_XY, OBJ_HALF = (0.0042, -0.0023), (0.0031, 0.0014, 0.003)
YAWS = [0.0, math.pi / 2, 0.5]  # pad frames rotated about the pad normal


def _asym_scene(yaw: float, obj_xy=OBJ_XY):
    """A pad facing up (world +z) at z = 0.1, rotated by ``yaw`` about its normal, with a 1 kg box
    (world-aligned) resting on it at world (x, y) = ``obj_xy``."""
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="finger", pos=[0, 0, 0.1])
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.014, 0.014, 0.004], pos=[0, 0, -0.006])
    quat = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    pads = [PadConfig("p0", "finger", quat=quat, half_size=ASYM_HALF, resolution=ASYM_RES)]
    add_pads(spec, pads)
    obj = spec.worldbody.add_body(
        name="obj", pos=[obj_xy[0], obj_xy[1], 0.1 + OBJ_HALF[2] + 0.0002]
    )
    obj.add_freejoint()
    obj.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=list(OBJ_HALF), mass=MASS)
    model = spec.compile()
    data = mujoco.MjData(model)
    return model, data, TactileReader(model, pads)


def _taxel_centres_world(yaw: float) -> np.ndarray:
    """World (x, y) of every taxel centre, [rows, cols, 2]: row r at pad y = -hy + (r + 0.5) dy,
    col c at pad x = -hx + (c + 0.5) dx (the documented layout grid[row, col])."""
    (hx, hy), (rows, cols) = ASYM_HALF, ASYM_RES
    y = -hy + (np.arange(rows) + 0.5) * 2 * hy / rows
    x = -hx + (np.arange(cols) + 0.5) * 2 * hx / cols
    px, py = np.meshgrid(x, y)  # [rows, cols]
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack([c * px - s * py, s * px + c * py], axis=-1)


@pytest.mark.parametrize("yaw", YAWS)
def test_footprint_matches_the_object_in_the_pad_frame(yaw):
    model, data, reader = _asym_scene(yaw)
    _settle(model, data)
    raw = reader.read_raw(data)
    assert raw.shape == (3, *ASYM_RES)
    lit = raw[0] > 0
    # expected: the taxels whose centre lies under the box (box stays world-aligned at rest)
    box = data.xpos[model.body("obj").id][:2]
    d = np.abs(_taxel_centres_world(yaw) - box)  # [rows, cols, 2]
    margin = d - np.array(OBJ_HALF[:2])
    inside, clear = (margin < 0).all(-1), np.abs(margin).min(-1) > 1e-4  # 0.1 mm from the edge
    assert inside.sum() >= 12
    np.testing.assert_array_equal(lit[clear], inside[clear])
    # the total force is exact whatever the pad's orientation
    f = _contact_force_on_pad(model, data)
    assert raw[0].sum(dtype=np.float64) == pytest.approx(-f[2], rel=1e-6)
    assert -f[2] == pytest.approx(MASS * G, rel=1e-6)


@pytest.mark.parametrize("yaw", YAWS)
def test_per_taxel_shear_follows_the_contact_force(yaw):
    model, data, reader = _asym_scene(yaw)
    _settle(model, data)
    push = np.array([1.0, -0.5, 0.0])  # world frame, below the friction limit
    data.xfrc_applied[model.body("obj").id, :3] = push
    _settle(model, data, 300)
    raw = reader.read_raw(data).astype(np.float64)
    f = _contact_force_on_pad(model, data)
    # known answer: the push expressed in the pad frame (rotated by -yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    np.testing.assert_allclose(f[:2], [c * push[0] + s * push[1], -s * push[0] + c * push[1]],
                               rtol=1e-4, atol=1e-6)
    lit = raw[0] > 0
    assert lit.sum() >= 12
    # every lit taxel carries shear in the contact force's direction, in proportion to its
    # normal load; taxels outside the footprint carry none
    np.testing.assert_allclose(raw[1][lit], raw[0][lit] * f[0] / -f[2], rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(raw[2][lit], raw[0][lit] * f[1] / -f[2], rtol=1e-5, atol=1e-9)
    assert not raw[1][~lit].any() and not raw[2][~lit].any()
    assert raw[1].sum() == pytest.approx(f[0], rel=1e-6)
    assert raw[2].sum() == pytest.approx(f[1], rel=1e-6)


@pytest.mark.parametrize("yaw", [0.0, 0.5])
def test_rim_fallback_puts_the_force_on_the_taxel_under_its_point(yaw):
    """Force but no taxel inside the object (a contact at the very rim): the whole force goes to
    the taxel under the force's point of application. The fallback's input is made directly:
    a real contact, with the per-taxel depths cleared."""
    model, data, reader = _asym_scene(yaw)
    _settle(model, data)
    pad = reader.pads[0]
    data.sensordata[pad.adr : pad.adr + pad.n] = 0.0
    raw = reader.read_raw(data).astype(np.float64)
    (hx, hy), (rows, cols) = ASYM_HALF, ASYM_RES
    cop = _center_of_pressure(model, data)  # independent of the reader's force sensor
    row = int((cop[1] + hy) / (2 * hy) * rows)
    col = int((cop[0] + hx) / (2 * hx) * cols)
    assert (row, col) not in ((0, 0), (col, row))  # the scene tells these apart
    assert np.count_nonzero(raw[0]) == 1
    assert raw[0, row, col] == pytest.approx(-_contact_force_on_pad(model, data)[2], rel=1e-6)


def test_symlog_known_values():
    x = np.array([-np.e + 1, 0.0, 1.0, np.e**2 - 1], dtype=np.float32)
    np.testing.assert_allclose(symlog(x), [-1.0, 0.0, np.log(2.0), 2.0], rtol=1e-6)
    assert symlog(x).dtype == np.float32


def test_zero_without_contact():
    model, data, pads = _scene(lift=0.01)  # 1 cm above the pad, weightless
    model.opt.gravity[:] = 0
    reader = TactileReader(model, pads)
    _settle(model, data, 20)
    assert data.ncon == 0
    assert reader.read(data).shape == (3, 32, 32)
    assert not reader.read(data).any()
    assert not reader.read_raw(data).any()


def test_dense_footprint_and_force_match():
    model, data, pads = _scene()
    reader = TactileReader(model, pads)
    _settle(model, data)
    raw = reader.read_raw(data)
    lit = raw[0] > 0
    assert lit.mean() >= 0.10, f"only {lit.mean():.1%} taxels lit: footprint not dense"
    # the box covers the quadrant x > 0, y > 0: rows (pad y) and cols (pad x) in the upper half
    rows, cols = np.nonzero(lit)
    assert rows.min() >= 15 and cols.min() >= 15
    force = _pad_normal_force(model, data)
    # known answers: the weight (the solver balances it to ~1e-12 N at rest); the taxels carry
    # exactly the pad's contact force (float32 taxels: ~1e-7 relative)
    assert force == pytest.approx(MASS * G, rel=1e-6)
    assert raw[0].sum(dtype=np.float64) == pytest.approx(force, rel=1e-6)
    assert abs(raw[1].sum()) < 1e-6 and abs(raw[2].sum()) < 1e-6  # no tangential load at rest
    # pad32's observation: symlog of newtons per taxel
    np.testing.assert_allclose(reader.read(data), symlog(raw), rtol=1e-6)


def test_pressure_unit_known_value():
    """pad32-pressure observes symlog of pressure in PRESSURE_REF units, whatever the pad size and
    grid: undoing symlog and multiplying by PRESSURE_REF x taxel area gives back the weight."""
    for half, res in (((0.01, 0.01), (32, 32)), ((0.012, 0.006), (16, 8))):
        pad = PadConfig("p0", "finger", half_size=half, resolution=res, sensor_model="pad32-pressure")
        model, data, pads = _scene(pos=(0.0, 0.0), pad=pad)
        reader = TactileReader(model, pads)
        _settle(model, data)
        area = 4 * half[0] * half[1] / (res[0] * res[1])
        np.testing.assert_allclose(reader.reference_force[:, 0, 0], PRESSURE_REF * area, rtol=1e-6)
        obs = reader.read(data)
        weight = np.expm1(obs[0].astype(np.float64)).sum() * PRESSURE_REF * area
        assert weight == pytest.approx(MASS * G, rel=1e-4)
        assert reader.reference_value == pytest.approx(np.log(2.0))


def test_reference_value_is_a_firm_grasp_in_each_unit():
    """reference_value = the reading of a taxel at PRESSURE_REF: pad32 symlog(PRESSURE_REF x area)."""
    model, _data, pads = _scene()
    hx, hy = pads[0].half_size
    assert TactileReader(model, pads).reference_value == pytest.approx(
        float(np.log1p(PRESSURE_REF * 4 * hx * hy / 1024)), rel=1e-6)
    model, _data, pads = _scene(sensor_model="real16")
    assert TactileReader(model, pads).reference_value == 1.0


def test_curved_object_gives_a_band():
    model, data, pads = _scene(pos=(0.0, 0.0), shape="cylinder")
    reader = TactileReader(model, pads)
    _settle(model, data)
    raw = reader.read_raw(data)
    lit = raw[0] > 0
    assert lit.mean() >= 0.05  # a band, not a few points
    assert raw[0].sum(dtype=np.float64) == pytest.approx(_pad_normal_force(model, data), rel=1e-6)
    cols_lit = np.nonzero(lit.any(axis=0))[0]
    assert len(cols_lit) >= 12  # the cylinder lies along the pad's x: the band spans many columns


def test_shear_channels_follow_tangential_load():
    model, data, pads = _scene()
    reader = TactileReader(model, pads)
    _settle(model, data)
    push = np.array([2.0, -1.0, 0.0])  # below the friction limit (mu * m g = 9.8 N)
    data.xfrc_applied[model.body("obj").id, :3] = push
    _settle(model, data, 200)
    raw = reader.read_raw(data)
    # the taxels carry exactly the tangential contact force; static friction balances the push
    # (to ~1e-5 after 200 steps), so the object applies +push to the pad
    f = _contact_force_on_pad(model, data)
    assert raw[1].sum(dtype=np.float64) == pytest.approx(f[0], rel=1e-6)
    assert raw[2].sum(dtype=np.float64) == pytest.approx(f[1], rel=1e-6)
    np.testing.assert_allclose(f[:2], push[:2], rtol=1e-4)


def test_on_demand_sensor_evaluation_matches_per_step():
    model, data, pads = _scene()
    reader = TactileReader(model, pads)
    _settle(model, data)
    with_sensors = reader.read_raw(data)
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    data.sensordata[:] = 0
    on_demand = reader.read_raw(data)
    np.testing.assert_allclose(on_demand, with_sensors, rtol=1e-6, atol=1e-9)
    assert model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_SENSOR)  # flag restored


def test_real16_model():
    model, data, pads = _scene(sensor_model="real16")
    reader = TactileReader(model, pads)
    assert reader.channels == 1 and reader.shape == (1, 16, 16)
    mujoco.mj_forward(model, data)
    _settle(model, data)
    out = reader.read(data)
    assert out.shape == (1, 16, 16) and out.dtype == np.float32
    assert out.min() >= 0.0 and out.max() == pytest.approx(1.0)
    assert (out > 0).mean() >= 0.10
    assert reader.read_raw(data)[0].sum(dtype=np.float64) == pytest.approx(MASS * G, rel=1e-6)


def test_real16_normalisation_known_answer():
    raw = np.zeros((2, 16, 16), np.float32)
    raw[0, 0, 0] = 0.2  # 100 counts -> 88 after threshold -> frame max -> 1.0
    raw[0, 0, 1] = 0.1  # 50 counts -> 38 -> 38 / 88
    raw[1, 0, 0] = 0.04  # 20 counts -> 8 < 12: divided by 60
    out = real16_normalise(raw)
    assert out[0, 0, 0] == pytest.approx(1.0)
    assert out[0, 0, 1] == pytest.approx(38 / 88, rel=1e-5)
    assert out[1, 0, 0] == pytest.approx(8 / 60, rel=1e-5)


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"sensor_model": "foo"}, "sensor_model"),
        ({"half_size": (0.0, 0.01)}, "half_size"),
        ({"resolution": (1, 32)}, "resolution"),
        ({"quat": (0, 0, 0, 0)}, "quat"),
        ({"name": "a b"}, "name"),
    ],
)
def test_padconfig_validation(kwargs, word):
    base = {"name": "p", "body": "b"}
    base.update(kwargs)
    with pytest.raises(ValueError, match=word):
        PadConfig(**base)


def test_add_pads_errors():
    spec = mujoco.MjSpec()
    with pytest.raises(ValueError, match="body"):
        add_pads(spec, [PadConfig("p", "nope")])
    spec.worldbody.add_body(name="b")
    with pytest.raises(ValueError, match="unique"):
        add_pads(spec, [PadConfig("p", "b"), PadConfig("p", "b")])


# ---------------------------------------------------------------------------------------------
# read_raw's rules on given inputs (the pad force and the depths set directly), reader errors
# ---------------------------------------------------------------------------------------------
def _reader_with_force(monkeypatch, f_pad, point=(0.0, 0.0, 0.0)):
    """The one-pad scene's reader with ``_pad_force`` replaced by a given force and point (pad
    frame) and all depths cleared; the pad is 2 x 2 cm, 32 x 32 taxels."""
    model, data, pads = _scene(lift=0.01)
    reader = TactileReader(model, pads)
    mujoco.mj_forward(model, data)
    pad = reader.pads[0]
    data.sensordata[pad.adr : pad.adr + pad.n] = 0.0
    monkeypatch.setattr(
        reader, "_pad_force", lambda d, p: (np.asarray(f_pad, float), np.asarray(point, float))
    )
    return reader, data, pad


def test_read_raw_spreads_the_normal_force_by_depth_even_without_shear(monkeypatch):
    reader, data, pad = _reader_with_force(monkeypatch, (0.0, 0.0, -0.5))  # 0.5 N, no shear
    depth = np.zeros(pad.n)
    depth[pad.perm[3 * 32 + 5]], depth[pad.perm[7 * 32 + 30]] = 1e-4, -3e-4  # |depth| weights
    data.sensordata[pad.adr : pad.adr + pad.n] = depth
    raw = reader.read_raw(data)
    want = np.zeros((3, 32, 32))
    want[0, 3, 5], want[0, 7, 30] = 0.125, 0.375
    np.testing.assert_allclose(raw, want, rtol=1e-6, atol=1e-12)
    assert raw.dtype == np.float32 and reader.read(data).dtype == np.float32


def test_read_raw_keeps_shear_without_normal_force(monkeypatch):
    # pulled away (+z: no normal force) but with a tangential load: the shear still shows
    reader, data, _ = _reader_with_force(monkeypatch, (0.2, -0.1, 0.3), point=(0.0, 0.0, 0.0))
    raw = reader.read_raw(data).astype(np.float64)
    assert not raw[0].any()
    assert raw[1, 16, 16] == pytest.approx(0.2) and raw[2, 16, 16] == pytest.approx(-0.1)
    assert np.count_nonzero(raw) == 2


@pytest.mark.parametrize(
    "point, row, col",
    [
        ((-0.0099, -0.0099, 0.0), 0, 0),  # inside the first taxel
        ((0.0099, 0.0099, 0.0), 31, 31),  # inside the last one
        ((-0.05, 0.0099, 0.0), 31, 0),  # beyond the pad's -x edge: clipped to column 0
        ((0.05, -0.05, 0.0), 0, 31),  # beyond +x and -y
        ((0.0099, 0.05, 0.0), 31, 31),  # beyond +y
        ((0.0, -0.0099, 0.0), 0, 16),
    ],
)
def test_rim_fallback_clips_the_point_to_the_grid(monkeypatch, point, row, col):
    reader, data, _ = _reader_with_force(monkeypatch, (0.0, 0.0, -2.0), point)
    raw = reader.read_raw(data)
    assert np.count_nonzero(raw) == 1 and raw[0, row, col] == pytest.approx(2.0)


def test_on_demand_sensor_evaluation_restores_the_other_flags():
    model, data, pads = _scene()
    reader = TactileReader(model, pads)
    _settle(model, data, 50)
    flags = int(mujoco.mjtDisableBit.mjDSBL_SENSOR) | int(mujoco.mjtDisableBit.mjDSBL_WARMSTART)
    model.opt.disableflags = flags
    assert reader.read_raw(data).any()  # evaluated on demand
    assert model.opt.disableflags == flags


def test_real16_normalisation_clip_floor_and_threshold_edge():
    raw = np.zeros((2, 16, 16), np.float64)
    raw[0, 0, 0] = 1.0  # 500 counts -> 488 -> clipped to 100 -> frame max
    raw[0, 0, 1] = 0.1  # 50 counts -> 38 -> 38 / 100
    raw[1, 0, 0] = 0.048  # 24 counts -> 12 (exactly the minimum frame maximum) -> 12 / 12
    out = real16_normalise(raw)
    assert out[0, 0, 0] == 1.0 and out[0, 0, 1] == pytest.approx(0.38, rel=1e-6)
    assert out[1, 0, 0] == pytest.approx(1.0)
    assert out[0, 5, 5] == 0.0 and out[1, 5, 5] == 0.0  # no force: counts below 0 clip to 0


def test_reader_errors():
    with pytest.raises(ValueError, match=r"^TactileReader needs at least one PadConfig$"):
        TactileReader(None, [])
    a = PadConfig("a", "finger")
    for other in (PadConfig("b", "finger", resolution=(16, 16)),  # same model, other grid
                  PadConfig("b", "finger", sensor_model="real16", resolution=(16, 16))):
        with pytest.raises(ValueError, match="must share sensor_model and grid, got"):
            TactileReader(None, [a, other])
    model, _, _ = _scene()
    with pytest.raises(ValueError, match="pad 'nope' is not in the model; call add_pads"):
        TactileReader(model, [PadConfig("nope", "finger")])


def test_reader_refuses_taxels_off_the_pad_plane():
    model, _, pads = _scene()
    mesh = model.mesh("p0_taxels").id
    ref = model.geom("p0_taxref").id
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[ref])
    normal = rot.reshape(3, 3)[2]  # the pad's +z (pad frame = body frame here) in mesh coordinates
    model.mesh_vert[model.mesh_vertadr[mesh]] += 2e-5 * normal  # one taxel 20 um off the gel
    with pytest.raises(ValueError, match="pad 'p0': taxels are not on the pad plane"):
        TactileReader(model, pads)


def _two_pad_scene():
    """A finger body off the world origin at (0.03, -0.02, 0.1) with two pads: "a" facing down
    under the finger (nothing touches it) and "b" facing up with a 1 kg box resting on it, placed
    at body offset (0.002, 0.001, 0) so that pad frame, body frame and world differ."""
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="finger", pos=[0.03, -0.02, 0.1])
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.014, 0.014, 0.004], pos=[0, 0, -0.006])
    pads = [PadConfig("a", "finger", pos=(0.0, 0.0, -0.012), quat=(0.0, 1.0, 0.0, 0.0),
                      half_size=ASYM_HALF, resolution=ASYM_RES),
            PadConfig("b", "finger", pos=(0.002, 0.001, 0.0), half_size=ASYM_HALF,
                      resolution=ASYM_RES)]
    add_pads(spec, pads)
    obj = spec.worldbody.add_body(name="obj", pos=[0.034, -0.017, 0.1 + OBJ_HALF[2] + 0.0002])
    obj.add_freejoint()
    obj.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=list(OBJ_HALF), mass=MASS)
    model = spec.compile()
    return model, mujoco.MjData(model), TactileReader(model, pads)


def test_second_pad_of_an_off_origin_finger_reads_its_contact():
    model, data, reader = _two_pad_scene()
    _settle(model, data)
    raw = reader.read_raw(data).astype(np.float64)
    assert raw.shape == (6, *ASYM_RES) and not raw[:3].any()  # pad a: no contact
    f = _contact_force_on_pad(model, data, "b")
    assert raw[3].sum() == pytest.approx(-f[2], rel=1e-6) and -f[2] == pytest.approx(MASS * G, rel=1e-3)
    # the rim fallback on pad b: the taxel under the centre of pressure, in b's own frame
    pad = reader.pads[1]
    data.sensordata[pad.adr : pad.adr + pad.n] = 0.0
    raw = reader.read_raw(data).astype(np.float64)
    (hx, hy), (rows, cols) = ASYM_HALF, ASYM_RES
    cop = _center_of_pressure(model, data, "b")
    row, col = int((cop[1] + hy) / (2 * hy) * rows), int((cop[0] + hx) / (2 * hx) * cols)
    assert np.count_nonzero(raw[3]) == 1 and raw[3, row, col] == pytest.approx(-f[2], rel=1e-6)


def test_reader_refuses_taxels_that_are_not_a_grid():
    model, _, pads = _scene()
    mesh = model.mesh("p0_taxels").id
    adr = model.mesh_vertadr[mesh]
    model.mesh_vert[adr] = model.mesh_vert[adr + 1]  # two taxels on one spot
    with pytest.raises(ValueError, match="pad 'p0': taxel vertices do not form a 32x32 grid"):
        TactileReader(model, pads)
