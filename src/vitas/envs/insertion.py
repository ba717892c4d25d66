"""Classic peg insertion on raw MuJoCo (MjSpec), tasks ``insertion-classic`` and ``insertion-easy``.

Our own design inspired by M3L's Insertion (4 peg shapes, 1 cm delta actions, +10 success bonus);
the task that follows M3L (``insertion``, ``insertion-noisy``) is ``vitas.envs.insertion_m3l``.

Scene: a two-finger gripper on x/y/z slide joints (position actuators, gravity-compensated) holds
a peg between two tactile pads (``vitas.envs.tactile``, one per finger inner face) above a holder
with a matching hole. Every peg shape and its holder are in ONE compiled model, built once per env:
the inactive pegs are parked far away with collisions off and gravity compensated, the inactive
holders (mocap bodies) are parked far away. ``reset`` = ``mj_resetData`` + set the grasped state
directly (fingers on the peg faces) + ``SETTLE_STEPS`` physics steps so the grip force builds;
no recompile, no renderer re-creation.

Peg shapes (cross-section; the gripper squeezes along world y; all pegs 5 cm long):
  box       2.0 x 2.0 cm square          holder: 4 walls
  cylinder  2.0 cm diameter              holder: 12-gon (inradius = radius + clearance)
  hexagon   2.0 cm flat-to-flat prism    holder: 6 walls (union of 3 rotated boxes for the peg)
  rect      2.2 x 1.4 cm rectangle       holder: 4 walls
The hole is ``HOLE_DEPTH`` = 2 cm deep, its floor is the table (z = 0); ``clearance`` is the gap
per side between peg and hole.

Action: 3-D in [-1, 1] -> position-target deltas: target = current gripper position +
action * ``ACTION_SCALE`` (1 cm) per 20 ms control step, clipped to the workspace
(x, y in +-``WORKSPACE_XY``, z in [0, ``WORKSPACE_Z``]); the x/y/z servos are force-limited
(``XY_FORCE``, ``Z_FORCE``) below what the grip's friction holds. The fingers always squeeze:
position servos aimed ``GRIP_SQUEEZE`` inside the peg faces (about 8 N per pad once the soft pads
compress; force limit ``GRIP_FORCE``), which also keeps the peg centred between them. Elliptic
friction cones with impratio 10 keep the peg from creeping in the grasp.
Reward: ``-log(100 * dist + 1)`` with dist (m) = distance of the peg's bottom centre to the hole's
floor centre (the fully inserted pose); + ``success_bonus`` on the success step.
Success: dist < ``SUCCESS_DIST`` (4 mm) -> terminated. Truncation after ``max_episode_steps``.
Reset randomisation: peg shape uniformly from ``peg_shapes``; holder centre uniform in
[-holder_range, holder_range]^2; gripper start x, y = uniform +-1 cm, peg bottom ``start_height``
above the holder top.
Observation: rgb [image_size, image_size, 3] uint8 from the fixed camera "cam" (64x64 by
default, 32x32 for insertion-easy; no anti-aliasing, no shadows, one light; pads' reference
geoms and sites hidden); tactile
[2*C, Ht, Wt] float32 (pad32: [6, S, S] with S = ``tactile_size`` taxels per side, 32 by default,
16 for insertion-easy: the same pad area in coarser taxels, each reading the force on its larger
patch; real16: [2, 16, 16], its own grid whatever ``tactile_size`` says); proprio [4] float32 =
(gripper x, y, z in metres, finger gap in metres).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from vitas._gl import create_renderer, release_renderer
from vitas.config import split_names
from vitas.envs.options import check_common_options
from vitas.envs.registry import register_task
from vitas.envs.tactile import SENSOR_MODELS, PadConfig, TactileReader, add_pads
from vitas.envs.wrappers import ObservationNoise

PEG_SHAPES = ("box", "cylinder", "hexagon", "rect")
PEG_LENGTH = 0.05
PEG_TOP = 0.006  # peg top above the gripper origin (pad centre height) when grasped
PEG_MASS = 0.05
HOLE_DEPTH = 0.02
WALL_T = 0.01
ACTION_SCALE = 0.01
WORKSPACE_XY = 0.12
WORKSPACE_Z = 0.2
GRIP_FORCE = 12.0  # N, finger force limit
GRIP_SQUEEZE = 0.004  # m, finger target inside the peg face (kp 3000 -> ~8 N after pad compression)
XY_FORCE = 15.0  # N, gripper servo force limits: below what the grip friction holds (~2 x 8 N)
Z_FORCE = 10.0
SUCCESS_DIST = 0.004
TIMESTEP = 0.002
FRAME_SKIP = 10  # 20 ms control step
SETTLE_STEPS = 25
PARK = np.array([2.0, 0.0, 0.5])
PAD_HALF = (0.012, 0.014)
HIDDEN_GROUP = 3  # geom group the camera does not draw (parked pegs / holders)
CYL_STRIP_HALF = (
    0.003  # half width of the cylinder's contact strip (~ its line contact on a soft pad)
)
# collision bits: (contype_a & conaffinity_b) or (contype_b & conaffinity_a)
_SOLID, _WALL, _FLOOR, _SHELL = 1, 2, 4, 8
_ALL = _SOLID | _WALL | _FLOOR
FINGER_HALF = (0.014, 0.004, 0.018)  # x, y (thickness), z
_SQ3 = math.sqrt(3.0)

# half extents of each peg's cross-section along (x, y); y is the squeeze axis.
_PEG_HALF = {
    "box": (0.01, 0.01),
    "cylinder": (0.01, 0.01),
    "hexagon": (0.01 / _SQ3 * 2, 0.01),
    "rect": (0.011, 0.007),
}


def _quat_z(angle: float) -> list[float]:
    return [math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)]


def _mat2quat(cols: np.ndarray) -> tuple[float, float, float, float]:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(cols, float).reshape(9))
    return tuple(float(v) for v in q)


def _validate(options: dict[str, Any]) -> dict[str, Any]:
    o = dict(options)

    def bad(name: str, allowed: str) -> ValueError:
        return ValueError(f"option {name}={o[name]!r} is invalid; allowed: {allowed}")

    o.update(
        check_common_options(
            o["image_size"], o["noise"], o["render_camera"], o["max_episode_steps"]
        )
    )
    shapes = o["peg_shapes"]
    shapes = split_names(shapes, PEG_SHAPES)
    try:
        shapes = tuple(shapes)
    except TypeError:
        raise bad("peg_shapes", f'"all" or a non-empty tuple of {PEG_SHAPES}') from None
    if not shapes or any(s not in PEG_SHAPES for s in shapes) or len(set(shapes)) != len(shapes):
        raise bad("peg_shapes", f'"all" or a non-empty tuple of distinct names from {PEG_SHAPES}')
    o["peg_shapes"] = shapes
    if o["tactile_model"] not in SENSOR_MODELS:
        raise bad("tactile_model", f"one of {SENSOR_MODELS}")
    ts = o["tactile_size"]
    if isinstance(ts, bool) or not isinstance(ts, (int, np.integer)) or not 4 <= int(ts) <= 64:
        raise bad("tactile_size", "an int in [4, 64] (taxels per pad side)")
    o["tactile_size"] = int(ts)
    for name, lo, hi in (
        ("holder_range", 0.0, 0.08),
        ("clearance", 0.0003, 0.01),
        ("start_height", 0.005, 0.1),
        ("success_bonus", 0.0, 1e4),
    ):
        try:
            v = float(o[name])
        except (TypeError, ValueError):
            raise bad(name, f"a float in [{lo}, {hi}]") from None
        if not lo <= v <= hi:
            raise bad(name, f"a float in [{lo}, {hi}]")
        o[name] = v
    return o


class InsertionEnv(gym.Env):
    """Peg insertion with two tactile finger pads (see the module docstring for the definition)."""

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": int(1 / (TIMESTEP * FRAME_SKIP)),
    }

    def __init__(
        self,
        image_size: int = 64,
        render_camera: bool = True,
        max_episode_steps: int = 300,
        peg_shapes: tuple[str, ...] = PEG_SHAPES,
        tactile_model: str = "pad32",
        tactile_size: int = 32,
        holder_range: float = 0.05,
        clearance: float = 0.0015,
        start_height: float = 0.05,
        success_bonus: float = 10.0,
    ) -> None:
        import mujoco

        self.image_size = int(image_size)
        self.render_camera = bool(render_camera)
        self.max_episode_steps = int(max_episode_steps)
        self.peg_shapes = tuple(peg_shapes)
        self.holder_range = float(holder_range)
        self.clearance = float(clearance)
        self.start_height = float(start_height)
        self.success_bonus = float(success_bonus)
        self.render_mode = "rgb_array"

        self.pads = [
            PadConfig(
                "left_pad",
                "finger_left",
                (0, 0, 0),
                _mat2quat(np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])),
                PAD_HALF,
                (tactile_size, tactile_size),
                tactile_model,
            ),
            PadConfig(
                "right_pad",
                "finger_right",
                (0, 0, 0),
                _mat2quat(np.array([[-1, 0, 0], [0, 0, 1], [0, 1, 0]])),
                PAD_HALF,
                (tactile_size, tactile_size),
                tactile_model,
            ),
        ]
        self.model = self._build()
        self.data = mujoco.MjData(self.model)
        self.reader = TactileReader(self.model, self.pads)
        self.tactile_channels: int = self.reader.channels
        self.tactile_scale: float = self.reader.reference_value  # a firm grasp (noise unit)
        m = self.model
        self._jnt = {n: m.joint(n).qposadr[0] for n in ("gx", "gy", "gz", "fl", "fr")}
        self._dof = {n: m.joint(n).dofadr[0] for n in ("gx", "gy", "gz", "fl", "fr")}
        self._peg_body = {s: m.body(f"peg_{s}").id for s in PEG_SHAPES}
        self._peg_qadr = {s: m.joint(f"peg_{s}_free").qposadr[0] for s in PEG_SHAPES}
        self._peg_dadr = {s: m.joint(f"peg_{s}_free").dofadr[0] for s in PEG_SHAPES}
        self._peg_geoms = {
            s: [g for g in range(m.ngeom) if m.geom_bodyid[g] == self._peg_body[s]]
            for s in PEG_SHAPES
        }
        self._holder_mocap = {s: m.body_mocapid[m.body(f"holder_{s}").id] for s in PEG_SHAPES}
        self._contype0 = m.geom_contype.copy()
        self._conaff0 = m.geom_conaffinity.copy()
        self._group0 = m.geom_group.copy()
        hold_body = {s: m.body(f"holder_{s}").id for s in PEG_SHAPES}
        self._holder_geoms = {
            s: [g for g in range(m.ngeom) if m.geom_bodyid[g] == hold_body[s]] for s in PEG_SHAPES
        }
        self._sensor_flag = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        m.opt.disableflags |= self._sensor_flag  # tactile computed on demand by the reader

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
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
            opt = mujoco.MjvOption()
            opt.geomgroup[:] = [1, 1, 1, 0, 0, 0]
            opt.sitegroup[:] = [0] * 6
            self._scene_opt = opt
        self._shape = self.peg_shapes[0]
        self._holder = np.zeros(2)
        self._steps = 0

    # ---------------------------------------------------------------- model
    def _build(self):
        import mujoco

        G = mujoco.mjtGeom
        s = mujoco.MjSpec()
        s.option.timestep = TIMESTEP
        s.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        s.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
        s.option.impratio = 10.0  # stiff friction: the peg does not creep in the grasp
        s.visual.quality.offsamples = 0
        s.visual.headlight.ambient = [0.45, 0.45, 0.45]
        s.visual.headlight.diffuse = [0.4, 0.4, 0.4]
        s.visual.headlight.specular = [0.0, 0.0, 0.0]
        w = s.worldbody
        w.add_geom(
            name="floor",
            type=G.mjGEOM_PLANE,
            size=[1.5, 1.5, 0.5],
            rgba=[0.55, 0.5, 0.45, 1],
            contype=_FLOOR,
            conaffinity=_FLOOR,
        )
        light = w.add_light(name="top", pos=[0.1, -0.1, 0.6], dir=[-0.15, 0.15, -1])
        light.castshadow = False
        light.diffuse = [0.5, 0.5, 0.5]
        cam = w.add_camera(name="cam", pos=[0.2, -0.2, 0.19], fovy=40.0)
        cam.mode = mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY
        w.add_body(name="cam_target", pos=[0.0, 0.0, 0.05])
        cam.targetbody = "cam_target"

        # gripper: x/y/z slides, two fingers on y slides
        g = w.add_body(name="gripper", pos=[0, 0, 0], gravcomp=1.0)
        for n, axis, rng in (
            ("gx", [1, 0, 0], WORKSPACE_XY + 0.03),
            ("gy", [0, 1, 0], WORKSPACE_XY + 0.03),
        ):
            g.add_joint(
                name=n, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis, range=[-rng, rng], damping=2.0
            )
        g.add_joint(
            name="gz",
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[0, 0, 1],
            range=[-0.02, WORKSPACE_Z + 0.05],
            damping=2.0,
        )
        g.add_geom(
            name="palm",
            type=G.mjGEOM_BOX,
            size=[0.02, 0.035, 0.008],
            pos=[0, 0, 0.03],
            mass=0.2,
            rgba=[0.3, 0.3, 0.35, 1],
            contype=_SOLID,
            conaffinity=_ALL,
        )
        for side, sign in (("left", 1.0), ("right", -1.0)):
            f = g.add_body(name=f"finger_{side}", pos=[0, 0, 0], gravcomp=1.0)
            f.add_joint(
                name="fl" if side == "left" else "fr",
                type=mujoco.mjtJoint.mjJNT_SLIDE,
                axis=[0, sign, 0],
                range=[0.0, 0.03],
                damping=1.0,
            )
            f.add_geom(
                type=G.mjGEOM_BOX,
                size=list(FINGER_HALF),
                pos=[0, sign * (0.002 + FINGER_HALF[1]), 0],
                mass=0.04,
                rgba=[0.75, 0.75, 0.78, 1],
                contype=_SOLID,
                conaffinity=_ALL,
            )
            f.add_geom(
                type=G.mjGEOM_BOX,
                size=[0.006, 0.004, 0.012],
                pos=[0, sign * (0.002 + FINGER_HALF[1]), FINGER_HALF[2] + 0.01],
                mass=0.01,
                rgba=[0.75, 0.75, 0.78, 1],
                contype=0,
                conaffinity=0,
            )
        add_pads(s, self.pads)
        for pad in self.pads:  # pads also feel holder walls and floor
            s.geom(f"{pad.name}_pad").conaffinity = _ALL
        for n, kp, fr in (
            ("gx", 3000.0, XY_FORCE),
            ("gy", 3000.0, XY_FORCE),
            ("gz", 3000.0, Z_FORCE),
        ):
            a = s.add_actuator(name=n, target=n, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            a.set_to_position(kp=kp, kv=60.0)
            a.forcelimited = True
            a.forcerange = [-fr, fr]
        for n in ("fl", "fr"):
            a = s.add_actuator(name=n, target=n, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            a.set_to_position(kp=3000.0, kv=20.0)
            a.forcelimited = True
            a.forcerange = [-GRIP_FORCE, GRIP_FORCE]

        colours = {
            "box": [0.85, 0.25, 0.2, 1],
            "cylinder": [0.2, 0.7, 0.3, 1],
            "hexagon": [0.9, 0.7, 0.1, 1],
            "rect": [0.6, 0.3, 0.8, 1],
        }
        hl = PEG_LENGTH / 2
        for k, shape in enumerate(PEG_SHAPES):
            # peg (free body; parked pegs get collisions off and gravity compensation at reset)
            p = w.add_body(name=f"peg_{shape}", pos=PARK + [0.1 * k, 0, 0], gravcomp=1.0)
            p.add_freejoint(name=f"peg_{shape}_free")
            hx, hy = _PEG_HALF[shape]
            kw = {
                "rgba": colours[shape],
                "contype": _SOLID,
                "conaffinity": _ALL,
                "condim": 4,
                "friction": [1.0, 0.01, 0.0001],
            }
            m_each = PEG_MASS
            if shape in ("box", "rect"):
                p.add_geom(type=G.mjGEOM_BOX, size=[hx, hy, hl], mass=m_each, **kw)
            elif shape == "cylinder":
                # The round shell meets holder and floor only; the pads meet a flat strip inside it
                # (its faces lie on the shell's two extreme lines): MuJoCo's cylinder-box contacts
                # jitter (tangential forces flip sign each step), the strip's are steady.
                p.add_geom(
                    type=G.mjGEOM_CYLINDER,
                    size=[hy, hl, 0],
                    mass=m_each,
                    **{**kw, "contype": _SHELL, "conaffinity": _WALL | _FLOOR},
                )
                p.add_geom(
                    type=G.mjGEOM_BOX,
                    size=[CYL_STRIP_HALF, hy, hl],
                    density=0.0,
                    group=HIDDEN_GROUP,
                    **{**kw, "contype": _SOLID, "conaffinity": _SOLID},
                )
            else:  # hexagon = union of three boxes rotated by 0, 60, 120 deg (flat faces normal to +-y)
                for j in range(3):
                    p.add_geom(
                        type=G.mjGEOM_BOX,
                        size=[0.01 / _SQ3, 0.01, hl],
                        quat=_quat_z(j * math.pi / 3),
                        mass=m_each / 3,
                        **kw,
                    )
            # holder (mocap body: static, moved at reset)
            h = w.add_body(name=f"holder_{shape}", pos=PARK + [0.1 * k, 0.3, -0.5], mocap=True)
            wall_kw = {
                "type": G.mjGEOM_BOX,
                "rgba": [0.25, 0.4, 0.8, 1],
                "contype": _WALL,
                "conaffinity": _WALL,
            }
            hz = HOLE_DEPTH / 2
            c = self.clearance
            if shape in ("box", "rect"):
                ax, ay = hx + c, hy + c
                for sgn in (1, -1):
                    h.add_geom(
                        size=[WALL_T / 2, ay + WALL_T, hz],
                        pos=[sgn * (ax + WALL_T / 2), 0, hz],
                        **wall_kw,
                    )
                    h.add_geom(
                        size=[ax + WALL_T, WALL_T / 2, hz],
                        pos=[0, sgn * (ay + WALL_T / 2), hz],
                        **wall_kw,
                    )
            else:
                n_sides = 12 if shape == "cylinder" else 6
                rho = hy + c  # inradius
                half_len = (rho + WALL_T) * math.tan(math.pi / n_sides)
                for j in range(n_sides):
                    ang = math.pi / 2 + j * 2 * math.pi / n_sides
                    r = rho + WALL_T / 2
                    h.add_geom(
                        size=[WALL_T / 2, half_len, hz],
                        pos=[r * math.cos(ang), r * math.sin(ang), hz],
                        quat=_quat_z(ang),
                        **wall_kw,
                    )
        return s.compile()

    # ---------------------------------------------------------------- state helpers
    def gripper_pos(self) -> np.ndarray:
        q = self.data.qpos
        return np.array([q[self._jnt["gx"]], q[self._jnt["gy"]], q[self._jnt["gz"]]])

    def peg_bottom(self) -> np.ndarray:
        """World position of the active peg's bottom centre (m)."""
        b = self._peg_body[self._shape]
        return self.data.xpos[b] - self.data.xmat[b].reshape(3, 3)[:, 2] * (PEG_LENGTH / 2)

    def target_pos(self) -> np.ndarray:
        """Fully inserted pose of the peg's bottom centre: the hole floor centre (m)."""
        return np.array([self._holder[0], self._holder[1], 0.0])

    @property
    def peg_shape(self) -> str:
        return self._shape

    def _dist(self) -> float:
        return float(np.linalg.norm(self.peg_bottom() - self.target_pos()))

    # ---------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        import mujoco

        super().reset(seed=seed)
        rng = self.np_random
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        shape = (options or {}).get("peg_shape") or self.peg_shapes[
            int(rng.integers(len(self.peg_shapes)))
        ]
        if shape not in PEG_SHAPES:
            raise ValueError(f"reset option peg_shape={shape!r} is not one of {PEG_SHAPES}")
        self._shape = shape
        self._holder = rng.uniform(-self.holder_range, self.holder_range, size=2)
        # park everything, then place the active holder and peg
        for k, s in enumerate(PEG_SHAPES):
            active = s == shape
            m.body_gravcomp[self._peg_body[s]] = 0.0 if active else 1.0
            for gid in self._peg_geoms[s]:
                m.geom_contype[gid] = self._contype0[gid] if active else 0
                m.geom_conaffinity[gid] = self._conaff0[gid] if active else 0
                m.geom_group[gid] = (
                    self._group0[gid] if active else HIDDEN_GROUP
                )  # parked: not drawn
            for gid in self._holder_geoms[s]:
                m.geom_group[gid] = 0 if active else HIDDEN_GROUP
            qa = self._peg_qadr[s]
            d.qpos[qa : qa + 3] = PARK + [0.1 * k, 0, 0]
            d.qpos[qa + 3 : qa + 7] = [1, 0, 0, 0]
            d.mocap_pos[self._holder_mocap[s]] = (
                [self._holder[0], self._holder[1], 0.0] if active else PARK + [0.1 * k, 0.3, -0.5]
            )
        start = np.array(
            [
                rng.uniform(-0.01, 0.01),
                rng.uniform(-0.01, 0.01),
                HOLE_DEPTH + self.start_height + (PEG_LENGTH - PEG_TOP),
            ]
        )
        half_grip = _PEG_HALF[shape][1]
        for n, v in zip(("gx", "gy", "gz"), start):
            d.qpos[self._jnt[n]] = v
        d.qpos[self._jnt["fl"]] = half_grip - 0.0002
        d.qpos[self._jnt["fr"]] = half_grip - 0.0002
        qa = self._peg_qadr[shape]
        d.qpos[qa : qa + 3] = start + [0, 0, PEG_TOP - PEG_LENGTH / 2]
        d.ctrl[:3] = start
        d.ctrl[3:5] = (
            half_grip - GRIP_SQUEEZE
        )  # servo target inside the peg: ~8 N grip, centring stiffness
        mujoco.mj_forward(m, d)
        for _ in range(SETTLE_STEPS):
            mujoco.mj_step(m, d)
        self._steps = 0
        obs = self._obs()
        dist = self._dist()
        return obs, {"is_success": bool(dist < SUCCESS_DIST), "dist": dist, "peg_shape": shape}

    def step(self, action):
        import mujoco

        a = np.clip(np.asarray(action, dtype=np.float64).reshape(3), -1.0, 1.0)
        m, d = self.model, self.data
        target = self.gripper_pos() + a * ACTION_SCALE
        target[:2] = np.clip(target[:2], -WORKSPACE_XY, WORKSPACE_XY)
        target[2] = np.clip(target[2], 0.0, WORKSPACE_Z)
        d.ctrl[:3] = target
        mujoco.mj_step(m, d, nstep=FRAME_SKIP)
        self._steps += 1
        dist = self._dist()
        success = bool(dist < SUCCESS_DIST)
        reward = -math.log(100.0 * dist + 1.0) + (self.success_bonus if success else 0.0)
        truncated = self._steps >= self.max_episode_steps and not success
        info = {"is_success": success, "dist": dist, "peg_shape": self._shape}
        return self._obs(), float(reward), success, bool(truncated), info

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


def scripted_action(env: gym.Env) -> np.ndarray:
    """Expert action from simulator state: lift if low and misaligned, align over the hole, descend.

    Works on the env or any wrapper around it. Returns float32 [3] in [-1, 1].
    """
    e: InsertionEnv = env.unwrapped  # type: ignore[assignment]
    peg, tgt = e.peg_bottom(), e.target_pos()
    err = tgt - peg
    xy_err = float(np.linalg.norm(err[:2]))
    tol = max(0.4 * e.clearance, 0.0006)
    above = HOLE_DEPTH + 0.006  # peg bottom safely above the holder top
    delta = np.zeros(3)
    delta[:2] = err[:2]
    if xy_err > tol:
        delta[2] = above + 0.004 - peg[2] if peg[2] < above else 0.0  # rise / hold height
        if peg[2] < above - 0.002:
            delta[:2] *= 0.2  # do not drag the peg across the holder
    else:
        delta[2] = err[2] - 0.01  # push down a little past the floor
    a = np.clip(delta / ACTION_SCALE * 1.2, -1.0, 1.0)
    return a.astype(np.float32)


def make_insertion(**options: Any) -> gym.Env:
    """Factory behind the insertion tasks; validates every option (ValueError naming it)."""
    o = _validate(options)
    env: gym.Env = InsertionEnv(
        image_size=int(o["image_size"]),
        render_camera=bool(o["render_camera"]),
        max_episode_steps=int(o["max_episode_steps"]),
        peg_shapes=o["peg_shapes"],
        tactile_model=o["tactile_model"],
        tactile_size=o["tactile_size"],
        holder_range=o["holder_range"],
        clearance=o["clearance"],
        start_height=o["start_height"],
        success_bonus=o["success_bonus"],
    )
    if o["noise"] > 0:
        keys = ("rgb", "tactile") if o["render_camera"] else ("tactile",)
        env = ObservationNoise(env, o["noise"], keys=keys)
    return env


_DEFAULTS: dict[str, Any] = {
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
register_task(
    "insertion-classic",
    "vitas.envs.insertion:make_insertion",
    _DEFAULTS,
    "classic peg insertion (our design): 4 peg shapes, 1 cm delta actions, +10 success bonus, "
    "two 32x32x3 finger pads, 300 steps",
    "mujoco",
    added={"tactile_size": 32},
)
register_task(
    "insertion-easy",
    "vitas.envs.insertion:make_insertion",
    {
        **_DEFAULTS,
        "peg_shapes": ("box",),
        "holder_range": 0.015,
        "clearance": 0.004,
        "start_height": 0.02,
        "max_episode_steps": 120,
        # 32x32 camera (since 2026-12-21): half the main job's update cost at the 64x64 runs'
        # sample efficiency (docs/training.md); image_size=64 restores the earlier task
        "image_size": 32,
        # 16x16 taxels per pad (since 2026-12-22): the tactile encoder was half of the float32
        # update at 32x32 (docs/benchmarks.md); tactile_size=32 restores the earlier task
        "tactile_size": 16,
    },
    "easier insertion for CPU demos: box peg only, 4 mm clearance, holder +-1.5 cm, 120 steps, "
    "32x32 camera, two 16x16x3 finger pads",
    "mujoco",
    added={"tactile_size": 32},  # runs recorded before 2026-12-22 had 32x32 pads
)
