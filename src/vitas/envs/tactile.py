"""Dense tactile pads for MuJoCo models, built on MuJoCo 3.9's native ``tactile`` sensor.

How a pad works (see docs/envs.md, "Tactile pads"):

* ``add_pads`` edits an ``MjSpec`` before compile. Per pad it adds
  - a thin box collision geom ``<name>_pad`` whose +z face is the sensing surface (the pad frame's
    origin is the centre of that face, +z points out of the finger toward the object);
  - a builtin ``plate`` mesh ``<name>_taxels`` with one vertex per taxel (cell centres of a
    rows x cols grid over the pad's sensing area), never drawn and never colliding;
  - a non-colliding, hidden reference geom ``<name>_taxref`` (geom group 5) that places those
    vertices ``GEL_DEPTH`` above the sensing surface, like the top of a soft elastomer layer;
  - MuJoCo's native ``tactile`` sensor ``<name>_tactile`` on that mesh and reference geom. Whenever
    the pad's body is in contact, MuJoCo evaluates, for every taxel, the signed distance to every
    geom touching the body, and reports the penetration depth per taxel. That is the DENSE
    FOOTPRINT: every taxel under the object lights, not one taxel per contact point.
  - a ``contact`` sensor ``<name>_force`` (reduce="netforce") on the pad geom: the net contact
    force on the pad and its point of application, computed by MuJoCo.
* ``TactileReader`` turns the footprint into forces: the pad geom's net contact force (the
  ``<name>_force`` sensor, the same as summing ``mj_contactForce`` over the pad's contacts, in the
  pad frame) is distributed over the taxels in proportion to their penetration depth. So
  - channel 0 "normal":  compressive force per taxel in newtons (>= 0); its sum over the pad is
    exactly MuJoCo's normal contact force on the pad;
  - channel 1 "shear_x", channel 2 "shear_y": tangential force the object applies to the pad,
    along the pad frame's x and y axes, per taxel in newtons (signed); they sum to the tangential
    contact force.
  If the contacts carry force but no taxel is inside an object (a contact at the very rim of the
  pad), the force is put on the taxel nearest to its point of application, so the sums stay exact.
* Taxel image layout: ``grid[row, col]``; row grows with the pad frame's +y, col with +x.

Sensor models:
* ``pad32``: 3 channels (normal, shear_x, shear_y) on a ``resolution`` grid (default 32x32).
  ``read`` = ``symlog(read_raw)``: symlog of newtons per taxel, the released code's unit (it then
  maps by (x + 1) / 2). A firm grasp reads ~0.014 per taxel on the insertion pads (docs/envs.md,
  "Tactile scale").
* ``pad32-pressure``: the same pad, ``read`` = ``symlog(read_raw / (PRESSURE_REF * taxel_area))``:
  each taxel's pressure in units of ``PRESSURE_REF`` = 20 kPa, so a firm grasp reads near 1
  whatever the pad size or grid (measured with the scripted experts: the grasp's median taxel is
  21 kPa on insertion, 28 kPa on wipe, 78 kPa on stack's small pads, i.e. 0.73, 0.86 and 1.57).
  Not the default: on the main job it trained worse than ``pad32`` (docs/envs.md).
* ``real16``: a model of the real 3D-ViTaC sensor (16x16 taxels, normal pressure only): 1 channel
  on a fixed 16x16 grid (``resolution`` is ignored). ``read_raw`` = normal force per taxel in N;
  ``read`` applies the real sensor's published normalisation to simulated counts
  (``REAL16_COUNTS_PER_NEWTON`` counts per newton, zero baseline):
  ``v = clip(counts - 12, 0, 100); out = v / (max(v) if max(v) >= 12 else 60)``, values in [0, 1].
  No symlog for real16 (the real pipeline has none). Output per pad is [1, 16, 16].

Speed: the native sensor costs ~20-35 us per ``mj_step`` and pad while in contact. Environments that
step several substeps per control step can set ``mjDSBL_SENSOR`` in ``model.opt.disableflags``
while stepping: ``TactileReader.read``/``read_raw`` then compute the tactile sensors on demand
(once per read, from the kinematics and contacts of the last ``mj_step``/``mj_forward``).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import mujoco

SENSOR_MODELS = ("pad32", "pad32-pressure", "real16")
PRESSURE_REF = 20e3  # Pa: a firm grasp's taxel pressure (the pad32-pressure unit; noise reference)
GEL_DEPTH = 0.0005  # m: the taxel plane lies this far above the pad surface (elastomer thickness)
PAD_HALF_THICKNESS = 0.001  # m: half thickness of the pad collision box
TAXREF_GROUP = 5  # geom group of the hidden reference geoms (cameras render groups 0-2 only)
_CONTACT_DATA = (1 << 1) | (1 << 4)  # contact sensor fields: force, pos
_REDUCE_NETFORCE = 3  # contact sensor reduce="netforce"
REAL16_GRID = (16, 16)
REAL16_COUNTS_PER_NEWTON = 500.0  # simulated sensor counts per newton on one taxel
REAL16_THRESHOLD = 12.0  # counts subtracted (the real pipeline's noise floor)
REAL16_CLIP = 100.0
REAL16_MIN_MAX = 12.0  # below this frame maximum the frame is divided by REAL16_FALLBACK_DIV
REAL16_FALLBACK_DIV = 60.0


def symlog(x: np.ndarray) -> np.ndarray:
    """sign(x) * log(1 + |x|), elementwise, keeping the dtype (float32 stays float32)."""
    x = np.asarray(x)
    return np.sign(x) * np.log1p(np.abs(x))


@dataclass(frozen=True)
class PadConfig:
    """One tactile pad attached to a body.

    name: unique pad name (prefix of the added geoms, mesh and sensor).
    body: name of the body the pad is attached to.
    pos: pad centre (centre of the sensing surface) in the body frame, metres.
    quat: pad frame in the body frame (w, x, y, z); pad normal = pad frame +z, pointing out of the
        finger toward the object.
    half_size: sensing area half extents along the pad's x and y, metres.
    resolution: taxels (rows along pad y, cols along pad x) for "pad32"; "real16" uses 16x16.
    sensor_model: "pad32" (3 channels: normal, shear_x, shear_y, symlog newtons per taxel),
        "pad32-pressure" (the same channels, symlog of pressure in PRESSURE_REF units) or
        "real16" (1 channel, 16x16, the real 3D-ViTaC sensor's normalisation, values in [0, 1]).
    """

    name: str
    body: str
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    half_size: tuple[float, float] = (0.01, 0.01)
    resolution: tuple[int, int] = (32, 32)
    sensor_model: str = "pad32"

    def __post_init__(self) -> None:
        if not self.name or any(c.isspace() for c in self.name):
            raise ValueError(
                f"PadConfig.name must be a non-empty name without spaces, got {self.name!r}"
            )
        if not self.body:
            raise ValueError(f"PadConfig.body must name a body, got {self.body!r}")
        if self.sensor_model not in SENSOR_MODELS:
            raise ValueError(
                f"PadConfig.sensor_model={self.sensor_model!r} is not one of {SENSOR_MODELS}"
            )
        if len(self.pos) != 3:
            raise ValueError(f"PadConfig.pos must have 3 entries, got {self.pos}")
        if len(self.quat) != 4 or float(np.linalg.norm(self.quat)) < 1e-9:
            raise ValueError(f"PadConfig.quat must be a non-zero (w, x, y, z), got {self.quat}")
        if len(self.half_size) != 2 or min(self.half_size) <= 0:
            raise ValueError(
                f"PadConfig.half_size must be two positive numbers, got {self.half_size}"
            )
        if len(self.resolution) != 2 or min(int(r) for r in self.resolution) < 2:
            raise ValueError(f"PadConfig.resolution must be two ints >= 2, got {self.resolution}")

    @property
    def grid(self) -> tuple[int, int]:
        """(rows, cols) of the taxel grid this pad outputs."""
        if self.sensor_model == "real16":
            return REAL16_GRID
        return (int(self.resolution[0]), int(self.resolution[1]))

    @property
    def channels(self) -> int:
        return 1 if self.sensor_model == "real16" else 3


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    import mujoco

    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, float), np.asarray(b, float))
    return out


def _quat_mat(q: np.ndarray) -> np.ndarray:
    import mujoco

    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, float) / np.linalg.norm(q))
    return m.reshape(3, 3)


@functools.lru_cache(maxsize=32)
def _plate_frame(
    rows: int, cols: int, hx: float, hy: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Compile a lone plate mesh to learn how MuJoCo re-centres/rotates it.

    Returns (mesh_pos, mesh_quat, z of the original plate plane): compiled vertex v_c relates to the
    plate's own frame by v_orig = R(mesh_quat) v_c + mesh_pos, and the plate lies at z = z0.
    """
    import mujoco

    spec = mujoco.MjSpec()
    mesh = spec.add_mesh(name="plate")
    mesh.make_plate([cols, rows])
    mesh.scale = [hx, hy, 1.0]
    model = spec.compile()
    pos, quat = model.mesh_pos[0].copy(), model.mesh_quat[0].copy()
    vc = model.mesh_vert[: model.mesh_vertnum[0]].astype(np.float64)
    v_orig = vc @ _quat_mat(quat).T + pos
    return pos, quat, float(v_orig[:, 2].mean())


def add_pads(spec: mujoco.MjSpec, pads: Sequence[PadConfig]) -> None:
    """Edit a MjSpec before compile: add the pad geometry and MuJoCo tactile sensor(s) for each pad.

    Adds per pad: box geom ``<name>_pad`` (collision + visible), plate mesh ``<name>_taxels``,
    hidden reference geom ``<name>_taxref`` (group 5, no collision, no mass) and the native tactile
    sensor ``<name>_tactile``. Raises ValueError for an unknown body or a duplicate pad name.
    """
    import mujoco

    names = [p.name for p in pads]
    if len(set(names)) != len(names):
        raise ValueError(f"pad names must be unique, got {names}")
    for pad in pads:
        body = spec.body(pad.body)
        if body is None:
            raise ValueError(f"PadConfig {pad.name!r}: body {pad.body!r} is not in the spec")
        rows, cols = pad.grid
        hx, hy = float(pad.half_size[0]), float(pad.half_size[1])
        p_pos = np.asarray(pad.pos, float)
        p_quat = np.asarray(pad.quat, float) / np.linalg.norm(pad.quat)
        r_pad = _quat_mat(p_quat)

        # The pad itself: a thin box whose +z face (pad frame z = 0) is the sensing surface.
        body.add_geom(
            name=f"{pad.name}_pad",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[hx, hy, PAD_HALF_THICKNESS],
            pos=p_pos + r_pad @ np.array([0.0, 0.0, -PAD_HALF_THICKNESS]),
            quat=p_quat,
            rgba=[0.15, 0.15, 0.18, 1.0],
            condim=4,
            friction=[1.0, 0.01, 0.0001],
            group=1,
        )
        mesh = spec.add_mesh(name=f"{pad.name}_taxels")
        mesh.make_plate([cols, rows])
        mesh.scale = [hx, hy, 1.0]
        m_pos, m_quat, z0 = _plate_frame(rows, cols, hx, hy)
        # Reference frame G = pad frame o (lift to the gel plane) o (mesh's compiled frame), so the
        # compiled taxel vertices land on the plane z = GEL_DEPTH of the pad frame.
        lift = m_pos + np.array([0.0, 0.0, GEL_DEPTH - z0])
        body.add_geom(
            name=f"{pad.name}_taxref",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[0.0005, 0.0, 0.0],
            pos=p_pos + r_pad @ lift,
            quat=_quat_mul(p_quat, m_quat),
            contype=0,
            conaffinity=0,
            group=TAXREF_GROUP,
            density=0.0,
            rgba=[1.0, 0.0, 0.0, 0.0],
        )
        spec.add_sensor(
            name=f"{pad.name}_tactile",
            type=mujoco.mjtSensor.mjSENS_TACTILE,
            objtype=mujoco.mjtObj.mjOBJ_MESH,
            objname=f"{pad.name}_taxels",
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname=f"{pad.name}_taxref",
        )
        # net contact force on the pad geom (world frame) and its application point, in C
        spec.add_sensor(
            name=f"{pad.name}_force",
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_GEOM,
            objname=f"{pad.name}_pad",
            intprm=[_CONTACT_DATA, _REDUCE_NETFORCE, 1],
        )


class _Pad:
    """Compiled-model indices of one pad."""

    def __init__(self, model: mujoco.MjModel, cfg: PadConfig) -> None:
        import mujoco

        self.cfg = cfg
        try:
            self.sensor = model.sensor(f"{cfg.name}_tactile").id
            self.geom = model.geom(f"{cfg.name}_pad").id
            self.force_adr = int(model.sensor_adr[model.sensor(f"{cfg.name}_force").id])
            ref = model.geom(f"{cfg.name}_taxref").id
            mesh = model.mesh(f"{cfg.name}_taxels").id
        except KeyError as e:
            raise ValueError(
                f"pad {cfg.name!r} is not in the model; call add_pads(spec, pads) before compile"
            ) from e
        if model.sensor_type[self.sensor] != mujoco.mjtSensor.mjSENS_TACTILE:
            raise ValueError(f"sensor {cfg.name}_tactile is not a tactile sensor")
        self.rows, self.cols = cfg.grid
        self.n = self.rows * self.cols
        nvert = int(model.mesh_vertnum[mesh])
        if nvert != self.n:
            raise ValueError(f"pad {cfg.name!r}: mesh has {nvert} vertices, expected {self.n}")
        self.adr = int(model.sensor_adr[self.sensor])
        # taxel vertex positions in the pad frame -> (row, col) permutation
        v = model.mesh_vert[model.mesh_vertadr[mesh] : model.mesh_vertadr[mesh] + nvert].astype(
            float
        )
        r_g, p_g = _quat_mat(model.geom_quat[ref]), model.geom_pos[ref]
        r_p = _quat_mat(np.asarray(cfg.quat, float))
        vp = (v @ r_g.T + p_g - np.asarray(cfg.pos, float)) @ r_p
        if np.abs(vp[:, 2] - GEL_DEPTH).max() > 1e-5:
            raise ValueError(f"pad {cfg.name!r}: taxels are not on the pad plane (model edited?)")
        hx, hy = cfg.half_size
        col = np.clip(np.floor((vp[:, 0] + hx) / (2 * hx) * self.cols), 0, self.cols - 1).astype(
            int
        )
        row = np.clip(np.floor((vp[:, 1] + hy) / (2 * hy) * self.rows), 0, self.rows - 1).astype(
            int
        )
        flat = row * self.cols + col
        if len(np.unique(flat)) != self.n:
            raise ValueError(
                f"pad {cfg.name!r}: taxel vertices do not form a {self.rows}x{self.cols} grid"
            )
        self.perm = np.empty(self.n, dtype=np.int64)
        self.perm[flat] = np.arange(self.n)  # grid.flat[k] = vertex perm[k]
        self.half = (float(hx), float(hy))


class TactileReader:
    """Reads the pads added by ``add_pads`` from a compiled model.

    ``read(data)`` -> float32 [P*C, Ht, Wt], pad-major (pad 0's C channels first); pad32: C=3
    (normal, shear_x, shear_y), Ht=Wt=32 by default, symlog of newtons (pad32-pressure: of the
    pressure in ``PRESSURE_REF`` units); real16: C=1, 16x16, values in [0, 1]. Zeros without contact. All pads of one reader
    must share sensor model and grid.
    """

    def __init__(self, model: mujoco.MjModel, pads: Sequence[PadConfig]) -> None:
        if not pads:
            raise ValueError("TactileReader needs at least one PadConfig")
        models = {p.sensor_model for p in pads}
        grids = {p.grid for p in pads}
        if len(models) != 1 or len(grids) != 1:
            raise ValueError(
                f"all pads of a reader must share sensor_model and grid, got {models} and {grids}"
            )
        self.model = model
        self.pads = [_Pad(model, p) for p in pads]
        self.sensor_model = pads[0].sensor_model
        self.channels: int = pads[0].channels
        self.grid: tuple[int, int] = pads[0].grid
        self.shape: tuple[int, int, int] = (len(pads) * self.channels, *self.grid)
        # the force per taxel at pressure PRESSURE_REF (a firm grasp), [P*C, 1, 1]
        ref = [PRESSURE_REF * 4 * p.half[0] * p.half[1] / (p.rows * p.cols) for p in self.pads]
        self.reference_force = np.repeat(np.asarray(ref, np.float32), self.channels)[:, None, None]

    @property
    def reference_value(self) -> float:
        """What a taxel at pressure PRESSURE_REF (a firm grasp) reads in this sensor model's unit:
        pad32 symlog(force) (mean over pads), pad32-pressure symlog(1), real16 1. Observation
        noise levels are relative to it (``vitas.envs.wrappers.ObservationNoise``)."""
        if self.sensor_model == "real16":
            return 1.0
        if self.sensor_model == "pad32-pressure":
            return float(np.log(2.0))
        return float(symlog(self.reference_force[:: self.channels, 0, 0]).mean())

    # -- on-demand sensor evaluation (for models stepped with mjDSBL_SENSOR set) ------------------
    def _ensure_sensors(self, data: mujoco.MjData) -> None:
        import mujoco

        flag = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        opt = self.model.opt
        if opt.disableflags & flag:
            opt.disableflags &= ~flag
            try:
                mujoco.mj_sensorAcc(self.model, data)
            finally:
                opt.disableflags |= flag

    def _pad_force(self, data: mujoco.MjData, pad: _Pad) -> tuple[np.ndarray, np.ndarray]:
        """Net force the contacts apply to the pad geom, in the pad frame [3], and the point of
        application in the pad frame [3] (from the pad's netforce contact sensor)."""
        sd = data.sensordata[pad.force_adr : pad.force_adr + 6]
        rot = data.geom_xmat[pad.geom].reshape(3, 3)  # pad geom frame == pad frame (orientation)
        # the sensor reports the force the pad applies to the other geoms; the pad feels minus that
        f_pad = -(sd[:3] @ rot)
        centre = data.geom_xpos[pad.geom] + rot[:, 2] * PAD_HALF_THICKNESS
        return f_pad, (sd[3:6] - centre) @ rot

    def read_raw(self, data: mujoco.MjData) -> np.ndarray:
        """float32 [P*C, Ht, Wt] before symlog / normalisation: forces per taxel in newtons."""
        self._ensure_sensors(data)
        out = np.zeros(self.shape, dtype=np.float32)
        c = self.channels
        for i, pad in enumerate(self.pads):
            f_pad, point = self._pad_force(data, pad)
            normal = max(-f_pad[2], 0.0)
            if normal <= 0.0 and not np.any(f_pad[:2]):
                continue
            depth = data.sensordata[pad.adr : pad.adr + pad.n]
            w = np.abs(depth)[pad.perm]
            tot = w.sum()
            if tot > 0:
                w = w / tot
            else:  # rim contact: no taxel inside the object -> the taxel nearest the force's point
                w = np.zeros(pad.n)
                hx, hy = pad.half
                col = int(np.clip((point[0] + hx) / (2 * hx) * pad.cols, 0, pad.cols - 1))
                row = int(np.clip((point[1] + hy) / (2 * hy) * pad.rows, 0, pad.rows - 1))
                w[row * pad.cols + col] = 1.0
            w = w.reshape(pad.rows, pad.cols)
            out[i * c] = normal * w
            if c == 3:
                out[i * c + 1] = f_pad[0] * w
                out[i * c + 2] = f_pad[1] * w
        return out

    def read(self, data: mujoco.MjData) -> np.ndarray:
        """float32 [P*C, Ht, Wt]: pad32 -> symlog(read_raw); pad32-pressure ->
        symlog(read_raw / reference_force) (pressure in units of ``PRESSURE_REF``); real16 -> the
        real sensor's normalisation, values in [0, 1]."""
        raw = self.read_raw(data)
        if self.sensor_model == "pad32":
            return symlog(raw).astype(np.float32, copy=False)
        if self.sensor_model == "pad32-pressure":
            return symlog(raw / self.reference_force).astype(np.float32, copy=False)
        return real16_normalise(raw)


def real16_normalise(raw: np.ndarray) -> np.ndarray:
    """The real 3D-ViTaC pipeline on simulated counts, per pad frame.

    raw: float32 [P, 16, 16] normal force per taxel (N). counts = REAL16_COUNTS_PER_NEWTON * raw
    (zero baseline), then ``real16_normalise_counts``. Returns float32 [P, 16, 16] in [0, 1].
    """
    return real16_normalise_counts(np.asarray(raw, np.float64) * REAL16_COUNTS_PER_NEWTON)


def real16_normalise_counts(counts: np.ndarray, baseline: np.ndarray | None = None) -> np.ndarray:
    """The published 3D-ViTaC preprocessing, shared by the simulated and the real sensor.

    counts: [P, H, W] sensor counts (any numeric dtype); baseline: [P, H, W] (or broadcastable)
    per-taxel rest reading, None = 0 (the simulated sensor; the real one uses the median of its
    first 30 frames). v = clip(counts - baseline - 12, 0, 100), divided by the frame maximum, or
    by 60 when the maximum is below 12. Returns float32 [P, H, W] in [0, 1].
    """
    c = np.asarray(counts, np.float64)
    if baseline is not None:
        c = c - np.asarray(baseline, np.float64)
    v = np.clip(c - REAL16_THRESHOLD, 0.0, REAL16_CLIP)
    out = np.zeros_like(v)
    for i in range(v.shape[0]):
        m = v[i].max()
        out[i] = v[i] / (m if m >= REAL16_MIN_MAX else REAL16_FALLBACK_DIV)
    return out.astype(np.float32)
