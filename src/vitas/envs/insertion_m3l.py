"""M3L's Insertion (Sferrazza et al.; carlosferrazza/tactile_envs ``InsertionEnv``), tasks
``insertion`` and ``insertion-noisy``, rebuilt on raw MuJoCo (MjSpec) with our tactile pads.

* Object = peg + "holder" (the handle the gripper grasps) in ONE free body: peg z 0..30 mm,
  holder z 30..60 mm; object origin = the peg's bottom at the centre of M3L's mesh coordinates.
  Pegs (mm): square 30 x 30; triangle equilateral, side 30, centroid at the origin; horizontal
  60 x 20; vertical 20 x 50; trapezoidal base 40 (y = -6.5), top 25 (y = +6.49), 60 deg legs;
  rhombus (+-15, 0), (0, +-25). Holders: holder1 cylinder r 17.32, holder2 box 30 x 30, holder3
  cylinder r 22.5. Shape and holder re-sampled uniformly every reset (``peg_shapes``, ``holders``).
* Hole: one wall per peg edge, 26 mm tall on the floor (z = 0), inner face on the edge's line
  pushed out by ``clearance`` (1.25 mm): exactly that gap to every edge (walls run on past the
  corners; a supporting line of a convex polygon never cuts it). Offset x, y ~ U[0, ``hole_range``)
  (0.05 m), re-sampled every reset.
* Gripper: x/y/z slides with M3L's servo (kp 100 N/m, joint damping 18 N s/m; ~0.9 kg like the
  2F-85), force-limited (``XY_FORCE``, ``Z_FORCE``) below what the grasp's friction holds, gravity
  compensated; two fingers on x slides (M3L's 2F-85 closes along world x) always squeeze (force-limited servos aimed
  ``GRIP_SQUEEZE`` inside the holder faces); one tactile pad per finger at the holder mid-height.
* Action: 3-D in [-1, 1] -> ABSOLUTE setpoints (no per-step delta), LO + (a + 1) / 2 * (HI - LO):
  x, y in [-0.2, 0.2] m, z in [-0.12, 0.3] m in M3L's frame, where z = ``GRIP_HEIGHT`` = -0.11 is
  the gripping height (held object fully inserted) and z = 0 the cruise height (peg bottom 11 cm
  up). One env step = ``FRAME_SKIP`` = 3 physics steps of 2 ms (M3L: mj_step(.., skip_frame + 1)
  with skip_frame 2 and MuJoCo's default timestep).
* Reward ``-log(100 d + 1)``, d = distance (m) of the object's origin to its fully inserted pose
  (hole offset, z = 0). Success d < 4 mm: the reward is REPLACED by ``success_reward`` (1000) and
  the episode terminates. Truncation after ``max_episode_steps`` (300).
* Reset: gripper x, y ~ U(-``start_range``, ``start_range``) (0.1 m) at cruise height, object
  grasped. M3L scripts the grasp (7 phases x 60 steps, after recompiling its XML and re-creating
  its renderer); here the grasped state is set directly (fingers on the holder, gripper at the
  servo's rest sag under the load) plus ``SETTLE_STEPS`` physics steps so the grip force builds:
  the same start, much faster.
* Observation: rgb [64, 64, 3] uint8 from "cam" at M3L's camera 0 pose; tactile [6, 32, 32]
  float32 (two 32x32x3 pads, left pad first; ``real16``: [2, 16, 16]); proprio [4] float32 =
  gripper x, y, z in the setpoint frame (m) and the finger gap (m).

One compiled model per env: one free body per (peg, holder) pair (18, each with its own compiled
mass and inertia, density 1000 like M3L's meshes); inactive ones are parked far away, collisions
off, gravity compensated, not drawn; holes are mocap bodies, inactive ones parked. (One body with
every geom and its inertia swapped at reset does not work: MuJoCo's midphase keeps a body's geom
BVH in the compiled inertial frame, so moving the COM at run time misses contacts.) Cylinder
holders: the shell meets walls and floor, the pads meet a flat strip inside it (cylinder-box
contacts jitter, box-box ones are steady), as in ``vitas.envs.insertion``.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from vitas._gl import create_renderer, release_renderer
from vitas.config import check, check_float, split_names
from vitas.envs.insertion import _mat2quat, _quat_z
from vitas.envs.options import check_common_options
from vitas.envs.registry import register_task
from vitas.envs.tactile import SENSOR_MODELS, PadConfig, TactileReader, add_pads
from vitas.envs.wrappers import ObservationNoise

PEG_SHAPES = ("square", "triangle", "horizontal", "vertical", "trapezoidal", "rhombus")
HOLDERS = ("holder1", "holder2", "holder3")
_S3 = math.sqrt(3.0)
# peg cross-sections (m, object frame, counter-clockwise), M3L's mesh vertices
PEG_POLYGONS: dict[str, tuple[tuple[float, float], ...]] = {
    "square": ((-0.015, -0.015), (0.015, -0.015), (0.015, 0.015), (-0.015, 0.015)),
    "triangle": ((-0.015, -0.015 / _S3), (0.015, -0.015 / _S3), (0.0, 0.03 / _S3)),
    "horizontal": ((-0.03, -0.01), (0.03, -0.01), (0.03, 0.01), (-0.03, 0.01)),
    "vertical": ((-0.01, -0.025), (0.01, -0.025), (0.01, 0.025), (-0.01, 0.025)),
    "trapezoidal": (
        (-0.02, -0.0065),
        (0.02, -0.0065),
        (0.0125, 0.0075 * _S3 - 0.0065),
        (-0.0125, 0.0075 * _S3 - 0.0065),
    ),
    "rhombus": ((0.0, -0.025), (0.015, 0.0), (0.0, 0.025), (-0.015, 0.0)),
}
BOX_SHAPES = ("square", "horizontal", "vertical")  # box geoms; the others are convex prism meshes
# holder: (kind, half width along the squeeze axis x = radius or half side)
HOLDER_GEOMETRY = {
    "holder1": ("cylinder", 0.01 * _S3),
    "holder2": ("box", 0.015),
    "holder3": ("cylinder", 0.0225),
}
PEG_HEIGHT = 0.03
HOLDER_BOTTOM, HOLDER_TOP = 0.03, 0.06
WALL_HEIGHT = 0.026
WALL_T = 0.02
DENSITY = 1000.0  # kg/m^3, MuJoCo's default (M3L's meshes use it too)
LO = np.array([-0.2, -0.2, -0.12])  # setpoint box (M3L's action_scale)
HI = np.array([0.2, 0.2, 0.3])
GRIP_HEIGHT = -0.11  # M3L gripping height: gripper z with the held object fully inserted
CRUISE_HEIGHT = 0.0
PAD_Z = 0.045  # pad centre above the object origin when grasped (holder mid-height)
GRIPPER_Z0 = PAD_Z - GRIP_HEIGHT  # world z of the pad centre at gripper z = 0
KP = 100.0  # N/m, M3L's position servo
DAMPING = 18.0  # N s/m, M3L's slide-joint damping
GRIPPER_MASS = 0.9  # kg, palm + fingers
XY_FORCE = 15.0  # N, servo force limits: below what the grasp's friction holds (~2 x 10 N)
Z_FORCE = 12.0
GRIP_KP = 3000.0
GRIP_SQUEEZE = 0.005  # m: finger target inside the holder face (~10-11 N per pad, pads sunk)
GRIP_FORCE = 20.0
SUCCESS_DIST = 0.004
TIMESTEP = 0.002
FRAME_SKIP = 3  # 6 ms per env step
SETTLE_STEPS = 25
PAD_HALF = (0.011, 0.0125)  # 22 x 25 mm sensing area (x along the finger width, y vertical)
FINGER_HALF = (0.004, 0.012, 0.0175)  # x (thickness), y, z; from 13 mm below the pad centre up
FINGER_DZ = 0.0045  # finger box centre above the pad centre
PARK = np.array([2.0, 0.0, 0.5])
HIDDEN_GROUP = 3  # geom group the camera does not draw
CYL_STRIP_HALF = 0.003  # half width of a cylinder holder's flat contact strip
# collision bits: (contype_a & conaffinity_b) or (contype_b & conaffinity_a)
_SOLID, _WALL, _FLOOR, _SHELL = 1, 2, 4, 8
_ALL = _SOLID | _WALL | _FLOOR
CAM_POS = (-0.119, -0.187, 0.274)  # M3L's camera 0
CAM_XYAXES = ((0.853, -0.522, 0.0), (0.353, 0.577, 0.737))


def setpoint_to_action(setpoint: np.ndarray) -> np.ndarray:
    """Inverse of the action map: the action whose setpoint is ``setpoint`` (float32 [3])."""
    return (2.0 * (np.asarray(setpoint, float) - LO) / (HI - LO) - 1.0).astype(np.float32)


def action_to_setpoint(action: np.ndarray) -> np.ndarray:
    """M3L's map: clip(action, -1, 1) -> LO + (a + 1) / 2 * (HI - LO) (metres, [3])."""
    a = np.clip(np.asarray(action, dtype=np.float64).reshape(3), -1.0, 1.0)
    return LO + (a + 1.0) / 2.0 * (HI - LO)


def _cam_quat() -> list[float]:
    x = np.array(CAM_XYAXES[0], float)
    x /= np.linalg.norm(x)
    y = np.array(CAM_XYAXES[1], float)
    y -= x * (x @ y)
    y /= np.linalg.norm(y)
    return list(_mat2quat(np.stack([x, y, np.cross(x, y)], axis=1)))


def wall_planes(shape: str, clearance: float) -> list[tuple[np.ndarray, float]]:
    """The hole's inner faces in the hole frame: (outward unit normal n [2], offset) per peg edge;
    the wall occupies n . p >= offset, so a centred peg has gap ``clearance`` to every face."""
    poly = np.asarray(PEG_POLYGONS[shape])
    out = []
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        e = (b - a) / np.linalg.norm(b - a)
        n = np.array([e[1], -e[0]])  # outward for a counter-clockwise polygon
        out.append((n, float(n @ a) + clearance))
    return out


def wall_boxes(shape: str, clearance: float) -> list[tuple[np.ndarray, float, float]]:
    """One box per hole edge, ``WALL_T`` thick: (centre xy [2], half length, yaw) in the hole frame.

    Each box's inner face lies on its plane of ``wall_planes``, from corner to corner of the
    offset polygon and on past each corner by WALL_T / tan(interior angle / 2), so neighbouring
    walls close the corner outside; a box never enters the hole (it stays in its own half-plane).
    """
    planes = wall_planes(shape, clearance)
    nv = len(planes)
    corners = [
        np.linalg.solve(
            np.array([planes[j - 1][0], planes[j][0]]), [planes[j - 1][1], planes[j][1]]
        )
        for j in range(nv)
    ]
    ext = []
    for j in range(nv):  # interior angle at corner j = pi - angle between the two normals
        turn = math.acos(float(np.clip(planes[j - 1][0] @ planes[j][0], -1.0, 1.0)))
        ext.append(WALL_T / math.tan((math.pi - turn) / 2))
    out = []
    for j, (n, _) in enumerate(planes):
        p, q = corners[j], corners[(j + 1) % nv]
        e = (q - p) / np.linalg.norm(q - p)
        start, end = p - e * ext[j], q + e * ext[(j + 1) % nv]
        centre = (start + end) / 2 + n * (WALL_T / 2)
        out.append((centre, float(np.linalg.norm(end - start) / 2), math.atan2(e[1], e[0])))
    return out


def _add_peg(body, shape: str, kw: dict[str, Any], prefix: str = "") -> None:
    import mujoco

    G = mujoco.mjtGeom
    if shape in BOX_SHAPES:
        hx, hy = np.abs(np.asarray(PEG_POLYGONS[shape])).max(axis=0)
        geom = {
            "type": G.mjGEOM_BOX,
            "size": [hx, hy, PEG_HEIGHT / 2],
            "pos": [0, 0, PEG_HEIGHT / 2],
        }
    else:
        geom = {"type": G.mjGEOM_MESH, "meshname": f"prism_{shape}"}
    body.add_geom(name=f"{prefix}peg_{shape}", **geom, **kw)


def _add_prism_meshes(spec: Any, shapes) -> None:
    for shape in shapes:
        if shape in BOX_SHAPES:
            continue
        poly = np.asarray(PEG_POLYGONS[shape])
        verts = [[x, y, z] for z in (0.0, PEG_HEIGHT) for x, y in poly]
        spec.add_mesh(name=f"prism_{shape}", uservert=np.ravel(verts).tolist())


def _add_holder(body, holder: str, kw: dict[str, Any], prefix: str = "") -> None:
    import mujoco

    kind, r = HOLDER_GEOMETRY[holder]
    hz = (HOLDER_TOP - HOLDER_BOTTOM) / 2
    pos = [0, 0, HOLDER_BOTTOM + hz]
    G, name = mujoco.mjtGeom, f"{prefix}holder_{holder}"
    if kind == "box":
        body.add_geom(name=name, type=G.mjGEOM_BOX, size=[r, r, hz], pos=pos, **kw)
        return
    # round shell: walls and floor only; the pads meet a flat strip whose faces lie on the
    # shell's two extreme lines along x (steady box-box contacts instead of cylinder-box jitter)
    shell = {**kw, "contype": _SHELL, "conaffinity": _WALL | _FLOOR}
    body.add_geom(name=name, type=G.mjGEOM_CYLINDER, size=[r, hz, 0], pos=pos, **shell)
    strip = {**kw, "density": 0.0, "contype": _SOLID, "conaffinity": _SOLID, "group": HIDDEN_GROUP}
    body.add_geom(
        name=f"{name}_strip", type=G.mjGEOM_BOX, size=[r, CYL_STRIP_HALF, hz], pos=pos, **strip
    )


def _names(key: str, value: Any, allowed: tuple[str, ...]) -> tuple[str, ...]:
    """ "all", "a,b" or a sequence of distinct names from ``allowed`` -> a tuple of names."""
    v = split_names(value, allowed)
    ok = isinstance(v, (tuple, list)) and len(v) > 0
    ok = ok and all(isinstance(s, str) and s in allowed for s in v) and len(set(v)) == len(v)
    check(
        ok, f"option {key}", value, f'"all" or a non-empty tuple of distinct names from {allowed}'
    )
    return tuple(v)


def _validate(options: dict[str, Any]) -> dict[str, Any]:
    o = dict(options)
    common = ("image_size", "noise", "render_camera", "max_episode_steps")
    o.update(check_common_options(*(o[k] for k in common)))
    o["peg_shapes"] = _names("peg_shapes", o["peg_shapes"], PEG_SHAPES)
    o["holders"] = _names("holders", o["holders"], HOLDERS)
    tm = o["tactile_model"]
    check(tm in SENSOR_MODELS, "option tactile_model", tm, f"one of {SENSOR_MODELS}")
    for name, lo, hi in (
        ("clearance", 0.0003, 0.01),
        ("hole_range", 0.0, 0.1),
        ("start_range", 0.0, 0.18),
        ("success_reward", -1e6, 1e6),
    ):
        v = o[name].item() if isinstance(o[name], np.generic) else o[name]
        o[name] = check_float(f"option {name}", v, lo, hi)
    return o


class InsertionM3LEnv(gym.Env):
    """M3L's peg insertion with two tactile finger pads (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": round(1 / (TIMESTEP * FRAME_SKIP)),
    }

    def __init__(
        self,
        image_size: int = 64,
        render_camera: bool = True,
        max_episode_steps: int = 300,
        peg_shapes: tuple[str, ...] = PEG_SHAPES,
        holders: tuple[str, ...] = HOLDERS,
        tactile_model: str = "pad32",
        clearance: float = 0.00125,
        hole_range: float = 0.05,
        start_range: float = 0.1,
        success_reward: float = 1000.0,
    ) -> None:
        import mujoco

        self.image_size = int(image_size)
        self.render_camera = bool(render_camera)
        self.max_episode_steps = int(max_episode_steps)
        self.peg_shapes = tuple(peg_shapes)
        self.holders = tuple(holders)
        self.clearance = float(clearance)
        self.hole_range = float(hole_range)
        self.start_range = float(start_range)
        self.success_reward = float(success_reward)
        self.render_mode = "rgb_array"
        # pad axes (columns x, y, z) in the finger frame: y up, +z (the sensing normal) from the
        # finger (left at +x, right at -x) toward the holder
        rot = {
            "left": [[0, 0, -1], [-1, 0, 0], [0, 1, 0]],
            "right": [[0, 0, 1], [1, 0, 0], [0, 1, 0]],
        }
        self.pads = [
            PadConfig(
                f"{side}_pad",
                f"finger_{side}",
                (0, 0, 0),
                _mat2quat(np.array(r)),
                PAD_HALF,
                (32, 32),
                tactile_model,
            )
            for side, r in rot.items()
        ]
        self.model = self._build()
        self.data = mujoco.MjData(self.model)
        self.reader = TactileReader(self.model, self.pads)
        self.tactile_channels: int = self.reader.channels
        self.tactile_scale: float = self.reader.reference_value  # a firm grasp (noise unit)
        m = self.model
        names = ("gx", "gy", "gz", "fl", "fr")
        self._jnt = {n: int(m.joint(n).qposadr[0]) for n in names}
        self._dof = {n: int(m.joint(n).dofadr[0]) for n in names}
        self.pairs = [(p, h) for p in PEG_SHAPES for h in HOLDERS]
        self._obj_body = {k: int(m.body(_obj_name(*k)).id) for k in self.pairs}
        self._obj_qadr = {k: int(m.joint(_obj_name(*k) + "_free").qposadr[0]) for k in self.pairs}
        self._obj_geoms = {
            k: [g for g in range(m.ngeom) if m.geom_bodyid[g] == b]
            for k, b in self._obj_body.items()
        }
        self._contype0 = m.geom_contype.copy()
        self._conaff0 = m.geom_conaffinity.copy()
        self._group0 = m.geom_group.copy()
        self._hole_mocap = {s: int(m.body_mocapid[m.body(f"hole_{s}").id]) for s in PEG_SHAPES}
        hole_body = {s: m.body(f"hole_{s}").id for s in PEG_SHAPES}
        self._wall_geoms = {
            s: [g for g in range(m.ngeom) if m.geom_bodyid[g] == hole_body[s]] for s in PEG_SHAPES
        }
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)  # tactile read on demand

        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        hi_t = 1.0 if tactile_model == "real16" else np.inf
        lo_t = 0.0 if tactile_model == "real16" else -np.inf
        self.observation_space = gym.spaces.Dict(
            {
                "rgb": gym.spaces.Box(0, 255, (self.image_size, self.image_size, 3), np.uint8),
                "tactile": gym.spaces.Box(lo_t, hi_t, self.reader.shape, np.float32),
                "proprio": gym.spaces.Box(-np.inf, np.inf, (4,), np.float32),
            }
        )
        self._renderer = None
        self._scene_opt = None
        if self.render_camera:
            self._renderer = create_renderer(self.model, self.image_size, self.image_size)
            for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX"):
                self._renderer.scene.flags[getattr(mujoco.mjtRndFlag, flag)] = False
            opt = mujoco.MjvOption()
            opt.geomgroup[:] = [1, 1, 1, 0, 0, 0]
            opt.sitegroup[:] = [0] * 6
            self._scene_opt = opt
        self._shape, self._holder = self.peg_shapes[0], self.holders[0]
        self._hole = np.zeros(2)
        self._steps = 0

    # ---------------------------------------------------------------- model
    def _build(self) -> Any:
        import mujoco

        G = mujoco.mjtGeom
        s = mujoco.MjSpec()
        s.option.timestep = TIMESTEP
        s.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        s.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        s.option.impratio = 10.0  # stiff friction: the object does not creep in the grasp
        s.visual.quality.offsamples = 0
        s.visual.headlight.ambient = [0.45, 0.45, 0.45]
        s.visual.headlight.diffuse = [0.4, 0.4, 0.4]
        s.visual.headlight.specular = [0.0, 0.0, 0.0]
        w = s.worldbody
        floor_kw = {"rgba": [0.25, 0.32, 0.4, 1], "contype": _FLOOR, "conaffinity": _FLOOR}
        w.add_geom(name="floor", type=G.mjGEOM_PLANE, size=[1.5, 1.5, 0.5], **floor_kw)
        light = w.add_light(name="top", pos=[0.0, -0.2, 1.0], dir=[0.0, 0.2, -0.8])
        light.castshadow = False
        light.diffuse = [0.5, 0.5, 0.5]
        w.add_camera(name="cam", pos=list(CAM_POS), quat=_cam_quat(), fovy=45.0)

        # gripper: x/y/z slides (M3L's frame: z = 0 cruise, -0.11 gripping height)
        g = w.add_body(name="gripper", pos=[0, 0, GRIPPER_Z0], gravcomp=1.0)
        for n, axis, rng in (
            ("gx", [1, 0, 0], [LO[0] - 0.03, HI[0] + 0.03]),
            ("gy", [0, 1, 0], [LO[1] - 0.03, HI[1] + 0.03]),
            ("gz", [0, 0, 1], [LO[2] - 0.01, HI[2] + 0.02]),
        ):
            g.add_joint(
                name=n, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis, range=rng, damping=DAMPING
            )
        finger_mass, solid = 0.04, {"contype": _SOLID, "conaffinity": _ALL}
        palm_z = FINGER_DZ + FINGER_HALF[2] + 0.008
        g.add_geom(
            name="palm",
            type=G.mjGEOM_BOX,
            size=[0.04, 0.02, 0.008],
            pos=[0, 0, palm_z],
            mass=GRIPPER_MASS - 2 * finger_mass,
            rgba=[0.15, 0.15, 0.17, 1],
            **solid,
        )
        for side, sign in (("left", 1.0), ("right", -1.0)):
            f = g.add_body(name=f"finger_{side}", pos=[0, 0, 0], gravcomp=1.0)
            f.add_joint(
                name="fl" if side == "left" else "fr",
                type=mujoco.mjtJoint.mjJNT_SLIDE,
                axis=[sign, 0, 0],
                range=[0.0, 0.03],
                damping=1.0,
            )
            f.add_geom(
                type=G.mjGEOM_BOX,
                size=list(FINGER_HALF),
                pos=[sign * (0.002 + FINGER_HALF[0]), 0, FINGER_DZ],
                mass=finger_mass,
                rgba=[0.58, 0.58, 0.6, 1],
                **solid,
            )
        add_pads(s, self.pads)
        for pad in self.pads:  # pads also feel walls and floor
            s.geom(f"{pad.name}_pad").conaffinity = _ALL
        for n, kp, kv, fr in (
            ("gx", KP, 0.0, XY_FORCE),
            ("gy", KP, 0.0, XY_FORCE),
            ("gz", KP, 0.0, Z_FORCE),
            ("fl", GRIP_KP, 20.0, GRIP_FORCE),
            ("fr", GRIP_KP, 20.0, GRIP_FORCE),
        ):
            a = s.add_actuator(name=n, target=n, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            a.set_to_position(kp=kp, kv=kv)
            a.forcelimited = True
            a.forcerange = [-fr, fr]

        # the objects: one free body per (peg, holder) pair; inactive ones parked at reset
        _add_prism_meshes(s, PEG_SHAPES)
        peg_kw = {
            "density": DENSITY,
            "rgba": [0.8, 0.8, 0.1, 1],
            "contype": _SOLID,
            "conaffinity": _ALL,
            "condim": 4,
            "friction": [0.8, 0.01, 0.0001],
        }
        for k, (shape, holder) in enumerate((p, h) for p in PEG_SHAPES for h in HOLDERS):
            o = w.add_body(name=_obj_name(shape, holder), pos=_park(k), gravcomp=1.0)
            o.add_freejoint(name=_obj_name(shape, holder) + "_free")
            _add_peg(o, shape, peg_kw, f"{shape}_{holder}_")
            _add_holder(
                o, holder, {**peg_kw, "friction": [0.5, 0.01, 0.0001]}, f"{shape}_{holder}_"
            )

        # the holes (mocap bodies: static, moved at reset; inactive ones parked)
        hz = WALL_HEIGHT / 2
        wall_kw = {"type": G.mjGEOM_BOX, "rgba": [0.5, 0.5, 0.5, 1], "contype": _WALL,
                   "conaffinity": _WALL, "friction": [0.3, 0.005, 0.0001]}  # fmt: skip
        for k, shape in enumerate(PEG_SHAPES):
            h = w.add_body(name=f"hole_{shape}", pos=_park(k, hole=True), mocap=True)
            for c, half_len, yaw in wall_boxes(shape, self.clearance):
                pose = {"pos": [c[0], c[1], hz], "quat": _quat_z(yaw)}
                h.add_geom(size=[half_len, WALL_T / 2, hz], **pose, **wall_kw)
        return s.compile()

    # ---------------------------------------------------------------- state helpers
    def gripper_pos(self) -> np.ndarray:
        """Gripper position in the setpoint (M3L) frame, metres [3]."""
        q = self.data.qpos
        return np.array([q[self._jnt["gx"]], q[self._jnt["gy"]], q[self._jnt["gz"]]])

    def gripper_vel(self) -> np.ndarray:
        v = self.data.qvel
        return np.array([v[self._dof["gx"]], v[self._dof["gy"]], v[self._dof["gz"]]])

    def setpoint(self) -> np.ndarray:
        """The gripper's current position setpoint (the last action's, metres [3])."""
        return self.data.ctrl[:3].copy()

    def object_pos(self) -> np.ndarray:
        """World position of the object's origin (the peg's bottom reference point), m [3]."""
        qa = self._obj_qadr[self._shape, self._holder]
        return self.data.qpos[qa : qa + 3].copy()

    def object_quat(self) -> np.ndarray:
        """The object's orientation (w, x, y, z) [4]; identity when upright and unrotated."""
        qa = self._obj_qadr[self._shape, self._holder]
        return self.data.qpos[qa + 3 : qa + 7].copy()

    def target_pos(self) -> np.ndarray:
        """The object's fully inserted pose: (hole offset x, y, 0), m [3]."""
        return np.array([self._hole[0], self._hole[1], 0.0])

    def object_mass(self) -> float:
        return float(self.model.body_mass[self._obj_body[self._shape, self._holder]])

    def dist(self) -> float:
        """d: distance of the object's origin to its fully inserted pose (m)."""
        return float(np.linalg.norm(self.object_pos() - self.target_pos()))

    @property
    def peg_shape(self) -> str:
        return self._shape

    @property
    def holder(self) -> str:
        return self._holder

    def geom_ids(self) -> dict[str, list[int]]:
        """Geom ids of the active object (peg, holder, strip) and of its hole's walls."""
        obj, walls = self._obj_geoms[self._shape, self._holder], self._wall_geoms[self._shape]
        return {"object": list(obj), "walls": list(walls)}

    # ---------------------------------------------------------------- gym API
    def _activate(self, shape: str, holder: str) -> None:
        """Collisions, drawing and gravity compensation: on for the active object and hole only."""
        m = self.model
        for key, geoms in self._obj_geoms.items():
            active = key == (shape, holder)
            m.body_gravcomp[self._obj_body[key]] = 0.0 if active else 1.0  # parked ones float
            for gid in geoms:
                m.geom_contype[gid] = self._contype0[gid] if active else 0
                m.geom_conaffinity[gid] = self._conaff0[gid] if active else 0
                m.geom_group[gid] = self._group0[gid] if active else HIDDEN_GROUP
        for s, geoms in self._wall_geoms.items():
            for gid in geoms:
                m.geom_group[gid] = self._group0[gid] if s == shape else HIDDEN_GROUP

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        import mujoco

        super().reset(seed=seed)
        rng = self.np_random
        m, d = self.model, self.data
        opts = options or {}
        shape = self.peg_shapes[int(rng.integers(len(self.peg_shapes)))]
        holder = self.holders[int(rng.integers(len(self.holders)))]
        shape, holder = opts.get("peg_shape") or shape, opts.get("holder") or holder
        check(shape in PEG_SHAPES, "reset option peg_shape", shape, f"one of {PEG_SHAPES}")
        check(holder in HOLDERS, "reset option holder", holder, f"one of {HOLDERS}")
        self._shape, self._holder = shape, holder
        self._hole = rng.uniform(0.0, self.hole_range, size=2)
        start_xy = rng.uniform(-self.start_range, self.start_range, size=2)
        self._activate(shape, holder)
        mujoco.mj_resetData(m, d)  # parks every object at its qpos0 (the body's spec position)
        for k, s in enumerate(PEG_SHAPES):
            d.mocap_pos[self._hole_mocap[s]] = (
                [self._hole[0], self._hole[1], 0.0] if s == shape else _park(k, hole=True)
            )
        sag = self.object_mass() * -m.opt.gravity[2] / KP  # the z servo's rest sag under the load
        start = np.array([start_xy[0], start_xy[1], CRUISE_HEIGHT - sag])
        half = HOLDER_GEOMETRY[holder][1]
        for n, v in zip(("gx", "gy", "gz"), start):
            d.qpos[self._jnt[n]] = v
        d.qpos[self._jnt["fl"]] = d.qpos[self._jnt["fr"]] = half - 0.0002
        qa = self._obj_qadr[shape, holder]
        d.qpos[qa : qa + 3] = [start[0], start[1], start[2] - GRIP_HEIGHT]
        d.qpos[qa + 3 : qa + 7] = [1, 0, 0, 0]
        d.ctrl[:3] = [start_xy[0], start_xy[1], CRUISE_HEIGHT]
        d.ctrl[3:5] = half - GRIP_SQUEEZE  # servo target inside the holder: grip, centring
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=SETTLE_STEPS)
        self._steps = 0
        return self._obs(), self._info(self.dist())

    def step(self, action):
        import mujoco

        m, d = self.model, self.data
        d.ctrl[:3] = action_to_setpoint(action)
        mujoco.mj_step(m, d, nstep=FRAME_SKIP)
        self._steps += 1
        dist = self.dist()
        success = bool(dist < SUCCESS_DIST)
        reward = self.success_reward if success else -math.log(100.0 * dist + 1.0)
        truncated = self._steps >= self.max_episode_steps and not success
        return self._obs(), float(reward), success, bool(truncated), self._info(dist)

    def _info(self, dist: float) -> dict[str, Any]:
        success = bool(dist < SUCCESS_DIST)
        return {
            "is_success": success,
            "dist": dist,
            "peg_shape": self._shape,
            "holder": self._holder,
        }

    def _obs(self) -> dict[str, np.ndarray]:
        q = self.data.qpos
        proprio = np.array(
            [*self.gripper_pos(), q[self._jnt["fl"]] + q[self._jnt["fr"]]], dtype=np.float32
        )
        return {"rgb": self.render(), "tactile": self.reader.read(self.data), "proprio": proprio}

    def render(self) -> np.ndarray:
        """The camera frame, uint8 [H, W, 3] (all zeros when render_camera=False)."""
        if self._renderer is None:
            return np.zeros((self.image_size, self.image_size, 3), dtype=np.uint8)
        self._renderer.update_scene(self.data, camera="cam", scene_option=self._scene_opt)
        return self._renderer.render()

    def scripted_action(self) -> np.ndarray:
        """See the module-level ``scripted_action``."""
        return scripted_action(self)

    def close(self) -> None:
        release_renderer(getattr(self, "_renderer", None))
        self._renderer = None


def _obj_name(shape: str, holder: str) -> str:
    return f"object_{shape}_{holder}"


def _park(k: int, hole: bool = False) -> list[float]:
    """Where inactive object k / hole k waits: far from the scene and from each other."""
    return [float(PARK[0] + 0.15 * k), float(PARK[1] + (1.0 if hole else 0.0)), float(PARK[2])]


EXPERT_LEAD = 2.0  # expert's outer loop: setpoint = goal + LEAD * (goal - pos) - DAMP * vel
EXPERT_DAMP = 0.12
EXPERT_HOVER = WALL_HEIGHT + 0.008  # peg bottom height while aligning over the hole


def scripted_action(env: gym.Env) -> np.ndarray:
    """Expert action from simulator state: move the object over the hole at a safe height (rising
    first if the peg sits low and off the hole), then push straight down.

    The servo is slow (M3L's kp 100 N/m with 18 N s/m damping), so the expert sets the setpoint
    ahead of its goal (a proportional-derivative outer loop on the gripper position) and adds the
    object's weight / kp in z. Works on the env or any wrapper. Returns float32 [3] in [-1, 1].
    """
    e: InsertionM3LEnv = env.unwrapped  # type: ignore[assignment]
    g, gv, p, t = e.gripper_pos(), e.gripper_vel(), e.object_pos(), e.target_pos()
    rel = p - g  # object origin relative to the gripper (~ (0, 0, 0.11) in a good grasp)
    err = t[:2] - p[:2]
    xy_err = float(np.linalg.norm(err))
    tol = max(0.4 * e.clearance, 0.0004)
    goal = np.empty(3)
    goal[:2] = g[:2] + err
    inside = p[2] < WALL_HEIGHT - 0.002  # peg bottom below the wall top: in the hole
    if xy_err <= tol or (inside and xy_err < e.clearance):
        goal[2] = LO[2]  # aligned: push down
    else:
        goal[2] = EXPERT_HOVER - rel[2]
        if p[2] < EXPERT_HOVER - 0.004:
            goal[:2] = g[:2] + 0.2 * err  # low and off the hole: rise before moving across
    sp = goal + EXPERT_LEAD * (goal - g) - EXPERT_DAMP * gv
    sp[2] += e.object_mass() * 9.81 / KP
    return setpoint_to_action(np.clip(sp, LO, HI)).clip(-1.0, 1.0)


def make_insertion_m3l(**options: Any) -> gym.Env:
    """Factory behind ``insertion`` / ``insertion-noisy``; validates every option (ValueError
    naming it)."""
    o = _validate(options)
    env: gym.Env = InsertionM3LEnv(**{k: v for k, v in o.items() if k != "noise"})
    if o["noise"] > 0:
        keys = ("rgb", "tactile") if o["render_camera"] else ("tactile",)
        env = ObservationNoise(env, o["noise"], keys=keys)
    return env


DEFAULTS: dict[str, Any] = {
    "image_size": 64,
    "noise": 0.0,
    "render_camera": True,
    "max_episode_steps": 300,
    "peg_shapes": "all",
    "holders": "all",
    "tactile_model": "pad32",
    "clearance": 0.00125,
    "hole_range": 0.05,
    "start_range": 0.1,
    "success_reward": 1000.0,
}
register_task(
    "insertion",
    "vitas.envs.insertion_m3l:make_insertion_m3l",
    DEFAULTS,
    "M3L's Insertion: 6 pegs x 3 holders, absolute xyz setpoints, 1.25 mm clearance, "
    "reward -log(100 d + 1), 1000 on success, two 32x32x3 pads, 300 steps",
    "mujoco",
)
register_task(
    "insertion-noisy",
    "vitas.envs.insertion_m3l:make_insertion_m3l",
    {**DEFAULTS, "noise": 0.3},
    "insertion with Gaussian observation noise level 0.3 on rgb and tactile (paper Sec. 5)",
    "mujoco",
)
