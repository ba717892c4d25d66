"""Block Spin: a Shadow hand spins a block in hand about a fixed axis (Table 1, "Block Spin").

The paper's Block Spin comes from Robot Synesthesia (Yuan et al., ICRA 2024; released code
``YingYuan0414/in-hand-rotation``, task ``AllegroArmMOAR`` with ``axis=x|y|z``: an Allegro hand on
an xArm, Isaac Gym). Re-created here on MuJoCo 3.9 with the Gymnasium-Robotics Shadow hand
(``hand/manipulate_block.xml``: palm up, 20 joint-position actuators, 2 ms physics steps) and the
source's reward; every difference is listed in docs/envs.md ("Block Spin").

  rgb      uint8   [H, W, 3]     the Shadow-hand tasks' fixed camera (``vitas.envs.hand.CAMERA``)
  tactile  float32 [3, 32, 32]   21 pads of 3x3 taxels (``vitas.envs.tactile``, ``pad32``: normal,
                                 shear_x, shear_y in newtons, symlog) pasted into one zero canvas
  proprio  float32 [68]          24 joint positions (rad), 24 joint velocities (rad/s), the 20
                                 actuators' current position targets (rad; relative control)

Control (as the source): 10 Hz, one step = 50 physics steps of 2 ms. Action Box(-1, 1, (20,)) is
relative: a_avg = 0.8 a + 0.2 a_avg_prev, target = clip(target_prev + 0.2 rad * a_avg, ctrlrange).
Reset: the Gymnasium-Robotics reset (hand at rest, 5 cm cube on the palm with U(-1, 1) cm position
noise per axis, 0.4 s settling with the targets at mid-range), targets = mid-range. The goal cube
of the model is removed; there are no goal inputs (the axis is fixed per task).

Reward per step (the source's ``compute_hand_reward_finger``, reward type "finger", its weights):
  clip(20 * dtheta, -3.14, 3.14)                   dtheta: the block's rotation about the axis this
                                                   step (rad; twist of q_t * q_{t-1}^-1)
  - 0.1 * |v_block|                                linear speed (m/s)
  + 0.1 * mean_tips clip(0.1 / (4 d + 0.02), 0, 1) d: fingertip (5 tip sites) to block centre (m)
  - 0.0003 * sum tau^2 - 0.0003 * sum |tau * qdot| actuator forces (N m) and velocities (rad/s)
  - 50 if the block fell (>= 10 cm from its start position; terminates the episode)
The episode also terminates (no penalty) when the block's copy of the axis tilts > 0.4 pi away
from the axis, and truncates after ``max_episode_steps`` (500 = 50 s, as the source).
``info["is_success"]`` (ours; the source defines none): the block's net turn about the axis since
the reset (``info["rotation"]``: the twist of q_t * q_0^-1, unwrapped step to step) >=
``success_angle`` (default pi) and the episode did not terminate on this step. (The net turn, not
the sum of dtheta: a wobble adds up per-step angles without turning the block.)

Tactile canvas (``PAD_BLOCKS``): each pad's 3x3 grid is one 3x3 block, the same block in all three
channels. Rows grow distally, columns toward the thumb, like a right hand seen from the palm with
the fingers up (``vitas envs show`` draws row 0 at the bottom):

  rows 26-28  tip       lf 2-4 | rf 8-10 | mf 14-16 | ff 20-22 | th 26-28   (columns)
  rows 20-22  distal    (same columns)
  rows 14-16  middle    (same columns)
  rows  8-10  proximal  (same columns)
  rows  2-4   palm      columns 14-16
Inside a block, row i / column j is the pad's taxel grid[i, j] (rows along the segment toward its
tip, columns along pad x). Every finger has four pads (proximal, middle and distal phalanx on the
palmar face, tip on the fingertip cap, tilted 45 deg toward the end); the little finger's
metacarpal and the thumb's base/hub links (the "extra segments") carry none.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from vitas._gl import create_renderer, release_renderer
from vitas.envs.hand import (
    CAMERA,
    N_JOINTS,
    _check_number,
    _import_gymnasium_robotics,
    quat_mul,
)
from vitas.envs.options import check_common_options
from vitas.envs.registry import register_task
from vitas.envs.tactile import PadConfig, TactileReader, add_pads
from vitas.envs.wrappers import ObservationNoise

os.environ.setdefault("MUJOCO_GL", "egl")  # headless EGL unless the user chose (as hand.py)

# ---------------------------------------------------------------------------------------------
# Task constants (source values: Robot Synesthesia's AllegroArmMOAR.yaml, rewardType "finger")
# ---------------------------------------------------------------------------------------------
N_SUBSTEPS = 50  # 50 x 2 ms = 0.1 s per step (source: controlFrequencyInv 6 x dt 1/60 s)
REL_SCALE = 0.2  # rad per step at |a_avg| = 1 (source relScale)
ACTION_AVERAGE = 0.8  # a_avg = 0.8 a + 0.2 a_avg_prev (source actionsMovingAverage)
SPIN_GAIN, SPIN_CLIP = 20.0, 3.14  # spin reward = spin_coef * clip(20 * dtheta, -3.14, 3.14)
SPIN_COEF, VEL_COEF, FINGER_COEF = 1.0, -0.1, 0.1
TORQUE_COEF, WORK_COEF = -0.0003, -0.0003
FALL_DISTANCE, FALL_PENALTY = 0.10, -50.0  # m from the start position; penalty and termination
TILT_LIMIT = 0.4 * math.pi  # terminate when the block's copy of the axis tilts further
RESET_POS_NOISE = 0.01  # m, U(-1, 1) per axis (source resetPositionNoise)
SETTLE_SUBSTEPS = 200  # 0.4 s with the targets at mid-range (Gymnasium-Robotics' 10 x 20 steps)
AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
TIP_SITES = tuple(f"robot0:S_{f}tip" for f in ("ff", "mf", "rf", "lf", "th"))
TACTILE_SHAPE = (3, 32, 32)
N_ACT = 20
PROPRIO_DIM = 2 * N_JOINTS + N_ACT

# ---------------------------------------------------------------------------------------------
# Tactile pads: one 3x3 pad per segment. Pad frame: y along the segment toward its tip, z the
# surface normal (out of the palmar face), x = y cross z. Fingers (ff/mf/rf/lf): palmar = body -y,
# x = body +x (toward the thumb). Thumb: palmar = body -x, x = body -y. Palm: palmar = body -y.
# Sizes follow the collision capsules (radius r, cylinder from z=0 to z=L) of robot.xml.
# ---------------------------------------------------------------------------------------------
FINGERS = ("lf", "rf", "mf", "ff", "th")  # canvas column order (little finger .. thumb)
SEGMENTS = ("proximal", "middle", "distal", "tip")  # canvas row order (after the palm)
_COLS = {f: 2 + 6 * i for i, f in enumerate(FINGERS)}
_ROWS = {"palm": 2, **{s: 8 + 6 * i for i, s in enumerate(SEGMENTS)}}
_FINGER_CAPS = {"proximal": (0.010, 0.045), "middle": (0.00805, 0.025), "distal": (0.00705, 0.024)}
_THUMB_CAPS = {"proximal": (0.013, 0.038), "middle": (0.011, 0.032), "distal": (0.00918, 0.026)}
TIP_TILT = math.radians(45.0)  # tip pads: normal turned from palmar toward the segment's end


def _frame_quat(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[float, ...]:
    """(w, x, y, z) of the rotation whose columns are the unit vectors x, y, z."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.column_stack([x, y, z]).reshape(-1).astype(float))
    return tuple(float(v) for v in q)


def _segment_pads(finger: str) -> list[PadConfig]:
    thumb = finger == "th"
    caps = _THUMB_CAPS if thumb else _FINGER_CAPS
    palmar = np.array([-1.0, 0.0, 0.0]) if thumb else np.array([0.0, -1.0, 0.0])
    side = np.array([0.0, -1.0, 0.0]) if thumb else np.array([1.0, 0.0, 0.0])  # pad x
    along = np.array([0.0, 0.0, 1.0])
    pads = []
    for seg in SEGMENTS:
        body = f"robot0:{finger}{'distal' if seg == 'tip' else seg}"
        r, length = caps["distal" if seg == "tip" else seg]
        if seg == "tip":  # on the fingertip's hemispherical cap, centred at z = L
            n = math.cos(TIP_TILT) * palmar + math.sin(TIP_TILT) * along
            pos = length * along + r * n
            half = (0.6 * r, 0.5 * r)
            y = np.cross(n, side)
        else:  # flat on the palmar face of the cylinder
            n, y = palmar, along
            lo = 0.1 * length if seg == "distal" else 0.15 * length
            hi = 0.8 * length if seg == "distal" else 0.85 * length
            pos = r * palmar + 0.5 * (lo + hi) * along
            half = (0.6 * r, 0.5 * (hi - lo))
        pads.append(
            PadConfig(
                f"bs_{finger}{seg}", body, tuple(float(v) for v in pos),
                _frame_quat(side, y, n), (float(half[0]), float(half[1])), (3, 3), "pad32",
            )
        )  # fmt: skip
    return pads


def tactile_pads() -> list[PadConfig]:
    """The 21 pads in reader order: palm, then per finger (lf, rf, mf, ff, th) proximal, middle,
    distal, tip."""
    y, z = np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0])  # palm: toward fingers, palmar
    palm = PadConfig(
        "bs_palm", "robot0:palm", (0.006, -0.0111, 0.048),
        _frame_quat(np.cross(y, z), y, z), (0.026, 0.036), (3, 3), "pad32",
    )  # fmt: skip
    return [palm] + [p for f in FINGERS for p in _segment_pads(f)]


def pad_block(pad_name: str) -> tuple[int, int]:
    """(top row, left column) of a pad's 3x3 block in the canvas, e.g. "bs_fftip" -> (26, 20)."""
    key = pad_name.removeprefix("bs_")
    if key == "palm":
        return _ROWS["palm"], _COLS["mf"]
    finger, seg = key[:2], key[2:]
    if finger not in _COLS or seg not in SEGMENTS:
        raise ValueError(f"pad {pad_name!r} has no place in the Block Spin tactile layout")
    return _ROWS[seg], _COLS[finger]


PAD_NAMES: tuple[str, ...] = ("bs_palm", *(f"bs_{f}{s}" for f in FINGERS for s in SEGMENTS))
"""Pad names in reader (and ``tactile_pads()``) order."""
PAD_BLOCKS: dict[str, tuple[int, int]] = {name: pad_block(name) for name in PAD_NAMES}


# ---------------------------------------------------------------------------------------------
# Rotation helpers (MuJoCo convention w, x, y, z; quat_mul from vitas.envs.hand)
# ---------------------------------------------------------------------------------------------
def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v rotated by unit quaternion q."""
    return quat_mul(quat_mul(q, np.array([0.0, *v])), quat_conj(q))[1:]


def twist_angle(q_prev: np.ndarray, q: np.ndarray, axis: np.ndarray) -> float:
    """Signed angle (rad, in (-pi, pi]) about the world ``axis`` of the rotation from q_prev to q
    (the twist part of q * q_prev^-1; exactly the rotation angle for a rotation about the axis)."""
    rel = quat_mul(q / np.linalg.norm(q), quat_conj(q_prev / np.linalg.norm(q_prev)))
    if rel[0] < 0:
        rel = -rel
    return 2.0 * math.atan2(float(rel[1:] @ axis), float(rel[0]))


def axis_tilt(q0: np.ndarray, q: np.ndarray, axis: np.ndarray) -> float:
    """Angle (rad) between ``axis`` and the block's copy of it (rotated by q * q0^-1): the
    source's ``angle_difference``."""
    rel = quat_mul(q / np.linalg.norm(q), quat_conj(q0 / np.linalg.norm(q0)))
    return math.acos(float(np.clip(quat_rotate(rel, axis) @ axis, -1.0, 1.0)))


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BlockSpinConfig:
    """Options of ``block-spin``; every field is validated in ``__post_init__``."""

    image_size: int = 64
    """camera frame height = width in pixels, in [16, 512] (vitas.envs.options)"""
    noise: float = 0.0
    """Gaussian noise level on rgb and tactile (vitas.envs.wrappers.ObservationNoise), in [0, 1]"""
    render_camera: bool = True
    """False: physics-only benchmarking mode (rgb all zeros, nothing rendered)"""
    max_episode_steps: int = 500
    """episode length (truncation) in 0.1 s steps, in [1, 100000] (source: 500)"""
    axis: str = "z"
    """spin axis in the world frame: z (vertical, the palm normal), x (across the palm) or y
    (along the fingers)"""
    success_angle: float = math.pi
    """is_success once the net turn about the axis since the reset reaches this (rad), in
    [0.1, 1000]"""

    def __post_init__(self) -> None:
        check_common_options(
            self.image_size, self.noise, self.render_camera, self.max_episode_steps
        )
        if not isinstance(self.axis, str) or self.axis not in AXES:
            raise ValueError(f"option axis={self.axis!r} is invalid; allowed: one of x, y, z")
        _check_number("success_angle", self.success_angle, 0.1, 1000.0)


# ---------------------------------------------------------------------------------------------
# Environment
# ---------------------------------------------------------------------------------------------
class BlockSpinEnv(gym.Env):
    """Block Spin in the vitas observation contract (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}
    tactile_channels: int = 3

    def __init__(self, config: BlockSpinConfig) -> None:
        import mujoco

        _import_gymnasium_robotics()
        import gymnasium_robotics

        self._mj = mujoco
        self.config = config
        self.render_mode = "rgb_array"
        path = os.path.join(
            os.path.dirname(gymnasium_robotics.__file__), "envs", "assets", "hand",
            "manipulate_block.xml",
        )  # fmt: skip
        spec = mujoco.MjSpec.from_file(path)
        spec.delete(spec.body("target"))  # the transparent goal cube (no goal here)
        self.pads = tactile_pads()
        add_pads(spec, self.pads)
        for p in self.pads:  # collide like the hand's collision geoms: with the block, not the hand
            g = spec.geom(f"{p.name}_pad")
            g.contype, g.conaffinity = 1, 0
            g.rgba = [0.12, 0.12, 0.14, 1.0]
        self.model = m = spec.compile()
        self.data = mujoco.MjData(m)
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)  # read on demand
        self.reader = TactileReader(m, self.pads)
        self.tactile_scale = float(self.reader.reference_value)  # a 20 kPa taxel (noise unit)
        if m.nu != N_ACT:
            raise RuntimeError(f"expected {N_ACT} actuators, found {m.nu}")

        jids = [j for j in range(m.njnt) if m.joint(j).name.startswith("robot0:")]
        if len(jids) != N_JOINTS:
            raise RuntimeError(f"expected {N_JOINTS} hand joints, found {len(jids)}")
        self._qpos_idx = np.array([m.jnt_qposadr[j] for j in jids])
        self._qvel_idx = np.array([m.jnt_dofadr[j] for j in jids])
        obj = m.joint("object:joint").id
        self._obj_qpos = int(m.jnt_qposadr[obj])
        self._obj_qvel = int(m.jnt_dofadr[obj])
        self._tips = np.array([m.site(s).id for s in TIP_SITES])
        self._ctrl_lo = m.actuator_ctrlrange[:, 0].copy()
        self._ctrl_hi = m.actuator_ctrlrange[:, 1].copy()
        self.axis = np.array(AXES[config.axis])

        # canvas index: reader output [P*3, 3, 3] (flattened) -> flat index in [3, 32, 32]
        dst = np.zeros((len(self.pads), 3, 3, 3), np.int64)
        for k, p in enumerate(self.pads):
            r0, c0 = PAD_BLOCKS[p.name]
            for c in range(3):
                for i in range(3):
                    for j in range(3):
                        dst[k, c, i, j] = (c * 32 + r0 + i) * 32 + c0 + j
        self._canvas_idx = dst.reshape(-1)

        s = config.image_size
        self.action_space = gym.spaces.Box(-1.0, 1.0, (N_ACT,), np.float32)
        self.observation_space = gym.spaces.Dict({
            "rgb": gym.spaces.Box(0, 255, (s, s, 3), np.uint8),
            "tactile": gym.spaces.Box(-np.inf, np.inf, TACTILE_SHAPE, np.float32),
            "proprio": gym.spaces.Box(-np.inf, np.inf, (PROPRIO_DIM,), np.float32),
        })  # fmt: skip

        # rendering as the Shadow-hand tasks (vitas.envs.hand): fixed free camera, no sites, the
        # forearm drawn with its convex hull, no multisampling; built lazily
        self._renderer = None
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._cam.lookat[:] = CAMERA["lookat"]
        self._cam.distance = CAMERA["distance"]
        self._cam.azimuth = CAMERA["azimuth"]
        self._cam.elevation = CAMERA["elevation"]
        self._vopt = mujoco.MjvOption()
        self._vopt.sitegroup[:] = 0
        self._vopt.geomgroup[:] = 0
        self._vopt.geomgroup[0] = self._vopt.geomgroup[1] = 1  # floor, block, hand meshes, pads
        m.vis.quality.offsamples = 0
        vis, col = m.geom("robot0:V_forearm").id, m.geom("robot0:C_forearm").id
        m.geom_dataid[vis], m.geom_pos[vis], m.geom_quat[vis] = (
            m.geom_dataid[col], m.geom_pos[col], m.geom_quat[col],
        )  # fmt: skip
        m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), s)
        m.vis.global_.offheight = max(int(m.vis.global_.offheight), s)

        self._target = np.zeros(N_ACT)
        self._a_avg = np.zeros(N_ACT)
        self._q_prev = np.array([1.0, 0.0, 0.0, 0.0])
        self._q_start = self._q_prev.copy()
        self._p_start = np.zeros(3)
        self._rotation = self._heading = 0.0
        self._t = 0

    # ------------------------------------------------------------------ state access
    def object_pose(self) -> np.ndarray:
        """The block's pose [x, y, z, qw, qx, qy, qz] (a copy)."""
        return self.data.qpos[self._obj_qpos : self._obj_qpos + 7].copy()

    def object_velocity(self) -> np.ndarray:
        """The block's [linear (world, m/s), angular (rad/s)] velocity (a copy)."""
        return self.data.qvel[self._obj_qvel : self._obj_qvel + 6].copy()

    def fingertips(self) -> np.ndarray:
        """World positions [5, 3] of the fingertip sites (ff, mf, rf, lf, th)."""
        return self.data.site_xpos[self._tips].copy()

    @property
    def targets(self) -> np.ndarray:
        """The actuators' current position targets (rad), a copy."""
        return self._target.copy()

    @property
    def rotation(self) -> float:
        """The block's net turn about the axis since reset (rad): the twist of q_t q_0^-1 about
        the axis, unwrapped from step to step (a wobble without a net turn adds nothing)."""
        return self._rotation

    @property
    def start_position(self) -> np.ndarray:
        return self._p_start.copy()

    def set_object_pose(self, pos: Any = None, quat: Any = None) -> None:
        """Place the block at rest and recompute the state (``mj_forward``)."""
        a = self._obj_qpos
        if pos is not None:
            self.data.qpos[a : a + 3] = pos
        if quat is not None:
            self.data.qpos[a + 3 : a + 7] = np.asarray(quat) / np.linalg.norm(quat)
        self.data.qvel[self._obj_qvel : self._obj_qvel + 6] = 0.0
        self._mj.mj_forward(self.model, self.data)

    def action_for_targets(self, desired: np.ndarray) -> np.ndarray:
        """The action (clipped to [-1, 1]) that moves the targets as close to ``desired`` as one
        step allows (inverts the moving average and the 0.2 rad scale)."""
        want = (np.clip(desired, self._ctrl_lo, self._ctrl_hi) - self._target) / REL_SCALE
        a = (want - (1.0 - ACTION_AVERAGE) * self._a_avg) / ACTION_AVERAGE
        return np.clip(a, -1.0, 1.0)

    # ------------------------------------------------------------------ reward
    def reward_terms(self, dtheta: float) -> dict[str, float]:
        """The source's reward terms for the current state and this step's rotation dtheta."""
        d, v = self.data, self._obj_qvel
        pos = d.qpos[self._obj_qpos : self._obj_qpos + 3]
        dist = np.linalg.norm(d.site_xpos[self._tips] - pos, axis=1)
        tau, vel = d.actuator_force, d.actuator_velocity
        return {
            "spin": SPIN_COEF * float(np.clip(SPIN_GAIN * dtheta, -SPIN_CLIP, SPIN_CLIP)),
            "velocity": VEL_COEF * float(np.linalg.norm(d.qvel[v : v + 3])),
            "fingertip": FINGER_COEF * float(np.clip(0.1 / (4.0 * dist + 0.02), 0.0, 1.0).mean()),
            "torque": TORQUE_COEF * float(tau @ tau),
            "work": WORK_COEF * float(np.abs(tau * vel).sum()),
        }

    # ------------------------------------------------------------------ observations
    def tactile(self) -> np.ndarray:
        """The tactile canvas float32 [3, 32, 32] of the current state."""
        canvas = np.zeros(TACTILE_SHAPE, np.float32)
        canvas.reshape(-1)[self._canvas_idx] = self.reader.read(self.data).reshape(-1)
        return canvas

    def proprio(self) -> np.ndarray:
        d = self.data
        return np.concatenate(
            [d.qpos[self._qpos_idx], d.qvel[self._qvel_idx], self._target]
        ).astype(np.float32)

    def render(self) -> np.ndarray:
        """The camera frame uint8 [H, W, 3] of the current state."""
        if self._renderer is None:
            s = self.config.image_size
            self._renderer = create_renderer(self.model, s, s)
            for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX"):
                self._renderer.scene.flags[getattr(self._mj.mjtRndFlag, flag)] = 0
        self._renderer.update_scene(self.data, self._cam, self._vopt)
        return self._renderer.render()

    def _obs(self) -> dict[str, np.ndarray]:
        s = self.config.image_size
        rgb = self.render() if self.config.render_camera else np.zeros((s, s, 3), np.uint8)
        return {"rgb": rgb, "tactile": self.tactile(), "proprio": self.proprio()}

    def _info(self, dtheta: float, fell: bool, tilted: bool, terms: dict | None) -> dict[str, Any]:
        success = self._rotation >= self.config.success_angle and not (fell or tilted)
        info = {"is_success": bool(success), "rotation": self._rotation, "dtheta": dtheta,
                "fell": fell, "tilted": tilted}  # fmt: skip
        if terms is not None:
            info["reward_terms"] = terms
        return info

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        m, d, mj = self.model, self.data, self._mj
        mid = 0.5 * (self._ctrl_lo + self._ctrl_hi)
        for _ in range(10):  # retried until the block rests on the palm (Gymnasium-Robotics)
            mj.mj_resetData(m, d)
            a = self._obj_qpos
            d.qpos[a : a + 3] += self.np_random.uniform(-RESET_POS_NOISE, RESET_POS_NOISE, 3)
            d.ctrl[:] = mid
            mj.mj_step(m, d, nstep=SETTLE_SUBSTEPS)
            if d.qpos[a + 2] > 0.04:
                break
        mj.mj_forward(m, d)
        self._target = mid.copy()
        self._a_avg = np.zeros(N_ACT)
        pose = self.object_pose()
        self._p_start, self._q_start, self._q_prev = pose[:3], pose[3:], pose[3:].copy()
        self._rotation = self._heading = 0.0
        self._t = 0
        return self._obs(), self._info(0.0, False, False, None)

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (N_ACT,):
            raise ValueError(f"action must have shape ({N_ACT},), got {a.shape}")
        a = np.clip(np.nan_to_num(a), -1.0, 1.0)
        self._a_avg = ACTION_AVERAGE * a + (1.0 - ACTION_AVERAGE) * self._a_avg
        self._target = np.clip(self._target + REL_SCALE * self._a_avg, self._ctrl_lo, self._ctrl_hi)
        self.data.ctrl[:] = self._target
        self._mj.mj_step(self.model, self.data, nstep=N_SUBSTEPS)
        self._t += 1

        pose = self.object_pose()
        dtheta = twist_angle(self._q_prev, pose[3:], self.axis)
        self._q_prev = pose[3:].copy()
        heading = twist_angle(self._q_start, pose[3:], self.axis)  # net turn, in (-pi, pi]
        self._rotation += (heading - self._heading + math.pi) % (2.0 * math.pi) - math.pi
        self._heading = heading
        terms = self.reward_terms(dtheta)
        fell = bool(np.linalg.norm(pose[:3] - self._p_start) >= FALL_DISTANCE)
        tilted = bool(axis_tilt(self._q_start, pose[3:], self.axis) > TILT_LIMIT)
        reward = sum(terms.values()) + (FALL_PENALTY if fell else 0.0)
        terminated = fell or tilted
        truncated = self._t >= self.config.max_episode_steps
        info = self._info(dtheta, fell, tilted, terms)
        return self._obs(), float(reward), terminated, truncated, info

    def close(self) -> None:
        release_renderer(getattr(self, "_renderer", None))
        self._renderer = None
        super().close()


# ---------------------------------------------------------------------------------------------
# Scripted gait (solvability check and `vitas envs show`): an open-loop periodic pattern of
# position targets, per actuator
#   target_i(t) = mid_i + half_i * clip(off_i + amp_i sin(2 pi t / 10 + ph_i), -1, 1)
# (mid / half: centre / half-width of its control range; t in steps, period 1 s),
# found by a cross-entropy search on the net turn about +z (axis "z"; docs/envs.md).
# Actuator order: WRJ1 WRJ0, FFJ3 FFJ2 FFJ1, MFJ3 MFJ2 MFJ1, RFJ3 RFJ2 RFJ1, LFJ4 LFJ3 LFJ2 LFJ1,
# THJ4 THJ3 THJ2 THJ1 THJ0.
# ---------------------------------------------------------------------------------------------
GAIT_PERIOD = 10
SPIN_GAIT = np.array([  # rows: off, amp, ph (20 actuators each)
    (-0.41, -1.35, -0.26, -0.43, -0.19, 0.94, -0.35, 0.33, -0.40, 0.57,
     0.63, -0.71, 0.50, 0.07, -0.60, -0.19, -0.27, -0.80, -0.13, 0.06),
    (1.19, 0.70, 0.46, 0.95, 0.54, 0.36, 0.77, 0.34, 0.08, 0.25,
     0.27, 0.49, 0.29, 0.82, 1.19, 0.72, 0.28, 0.31, 0.03, 0.35),
    (0.40, -1.85, 0.34, 2.14, -0.81, -1.04, -0.95, 0.38, 1.41, -1.14,
     -0.63, 2.58, -0.68, -1.08, -1.77, -0.92, 1.13, 0.72, 1.51, 0.87),
])  # fmt: skip


def gait_targets(env: gym.Env, t: int) -> np.ndarray:
    """The scripted gait's position targets (rad) at step t."""
    u = env.unwrapped
    mid, half = 0.5 * (u._ctrl_lo + u._ctrl_hi), 0.5 * (u._ctrl_hi - u._ctrl_lo)
    off, amp, ph = SPIN_GAIT
    return mid + half * np.clip(off + amp * np.sin(2 * np.pi * t / GAIT_PERIOD + ph), -1.0, 1.0)


def scripted_action(env: gym.Env) -> np.ndarray:
    """The scripted gait's action for the next step (``vitas.envs.show`` uses it)."""
    u = env.unwrapped
    return u.action_for_targets(gait_targets(env, u._t)).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Factory and registration
# ---------------------------------------------------------------------------------------------
def make_block_spin(**options: Any) -> gym.Env:
    """Build ``block-spin`` from ``BlockSpinConfig`` fields; wraps ObservationNoise if noise > 0."""
    config = BlockSpinConfig(**options)
    env: gym.Env = BlockSpinEnv(config)
    if config.noise > 0:
        keys = ("rgb", "tactile") if config.render_camera else ("tactile",)
        env = ObservationNoise(env, level=config.noise, keys=keys)
    return env


register_task(
    "block-spin",
    "vitas.envs.block_spin:make_block_spin",
    {"image_size": 64, "noise": 0.0, "render_camera": True, "max_episode_steps": 500,
     "axis": "z", "success_angle": math.pi},
    "Shadow hand spins a 5 cm block about a fixed axis (Robot Synesthesia's reward); "
    "21 tactile pads of 3x3x3",
    family="hand",
)  # fmt: skip
