"""Shadow-hand in-hand rotation tasks (Egg / Block / Pen Rotate) on Gymnasium-Robotics 1.4.2.

The paper's dexterous-hand tasks (Table 1: Egg Rotate, Block Rotate, Pen Rotate; Table 3: Pen
Rotate with a random target) on the Gymnasium-Robotics Shadow-hand touch environments
(``HandManipulate{Egg,Block,Pen}_ContinuousTouchSensors-v1``: MuJoCo model, 20-D joint-position
actuators, 20 physics substeps of 2 ms per step, 92 built-in ``touch`` sensors in newtons),
wrapped into the vitas observation contract (``vitas.envs``):

  rgb      uint8   [H, W, 3]     one frame of a fixed free camera that sees the hand and the object
                                 (the transparent goal object and all sensor sites are not drawn)
  tactile  float32 [3, 32, 32]   the 92 touch readings pasted as 17 small 3x3x3 blocks (palm, every
                                 phalanx, little-finger metacarpal) into a zero 32x32x3 canvas,
                                 symlog-processed; layout: ``TACTILE_BLOCKS`` / docs/envs.md (Shadow-hand section)
  proprio  float32 [48] / [49]   24 hand joint positions + 24 joint velocities
                                 (+ the goal angle in radians for ``pen-rotate-random``)

Goal (all tasks): rotate the object about the world z axis (the vertical) by an angle theta from
the orientation it settles in at reset: goal quaternion = R_z(theta) * q_start. The position is
not part of the goal (the stored goal position is the start position, for reference only).
``egg-rotate`` / ``block-rotate`` / ``pen-rotate`` use a fixed theta (option ``target_angle``,
default +pi/2, counter-clockwise seen from above); ``pen-rotate-random`` draws
theta ~ U(-angle_range, angle_range) every reset (default angle_range = pi) and shows it in proprio.

Rotation error d_rot: the full quaternion angle 2*acos(|<q, q_goal>|) for the egg and the block
(both textured, so every rotation is visible); for the pen (a plain, rotationally symmetric
capsule) the angle between the pen's long axis and the goal's, acos(z . z_goal), so a spin about
its own axis (invisible, physically meaningless) does not count, as Gymnasium-Robotics' own pen
tasks ignore it. Reward = -d_rot + 100 * success; success = d_rot < 0.1 rad
(``info["is_success"]``, every step). Episodes last ``max_episode_steps`` (default 100) steps and are
never terminated early (as in the reference environments).
"""

from __future__ import annotations

import logging
import math
import numbers
import os
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from vitas._gl import create_renderer, release_renderer
from vitas.envs.options import check_common_options
from vitas.envs.registry import make, register_task
from vitas.envs.wrappers import ObservationNoise

# The GL backend is chosen when mujoco is first imported: default to headless EGL (as the other
# task families do). Set MUJOCO_GL yourself (egl / osmesa / glfw) before importing mujoco otherwise.
os.environ.setdefault("MUJOCO_GL", "egl")

def _import_gymnasium_robotics() -> None:
    """Import gymnasium_robotics without its import-time notice about the Adroit hand tasks'
    reward change (printed to stderr by every 1.2.1-1.4.2 release; it does not concern the
    Shadow hand tasks). Anything else it prints while importing is passed on to stderr."""
    import contextlib
    import io
    import sys

    if "gymnasium_robotics" in sys.modules:
        return
    buf = io.StringIO()
    with contextlib.redirect_stderr(buf):
        import gymnasium_robotics  # noqa: F401
    lines = buf.getvalue().splitlines(keepends=True)
    for line in (ln for ln in lines if "Adroit" in ln):  # kept, at debug level
        logging.getLogger("vitas.hand").debug("gymnasium_robotics: %s", line.strip())
    rest = [line for line in lines if "Adroit" not in line]
    if rest:
        sys.stderr.write("".join(rest))


# ---------------------------------------------------------------------------------------------
# Tactile canvas layout (documented in docs/envs.md (Shadow-hand section)).
# Every touched body gets one 3x3x3 block: channel 0 = normal force (the touch sensors' reading),
# channels 1-2 = shear x / y, always zero here (MuJoCo's `touch` sensor measures no shear).
# TACTILE_BLOCKS: body -> (top row, left column) of its 3x3 block in the 32x32 canvas. The canvas
# is drawn like the hand seen from the palm side: fingers are columns (little, ring, middle,
# first, thumb), phalanges are rows (distal at the top), palm and little-finger metacarpal below.
# ---------------------------------------------------------------------------------------------
TACTILE_BLOCKS: dict[str, tuple[int, int]] = {
    "lfdistal": (5, 2), "rfdistal": (5, 8), "mfdistal": (5, 14), "ffdistal": (5, 20), "thdistal": (5, 27),
    "lfmiddle": (11, 2), "rfmiddle": (11, 8), "mfmiddle": (11, 14), "ffmiddle": (11, 20), "thmiddle": (11, 27),
    "lfproximal": (17, 2), "rfproximal": (17, 8), "mfproximal": (17, 14), "ffproximal": (17, 20),
    "thproximal": (17, 27),
    "lfmetacarpal": (23, 2), "palm": (23, 14),
}  # fmt: skip

# Cell (row, col) inside a body's 3x3 block for each sensor-site suffix. Rows run from the
# distal end (0) to the proximal end (2); columns are the site's left (-x) / centre / right (+x).
_CELLS_PROXIMAL = {  # 7 sensors on each finger's proximal phalanx
    "front_left_top": (0, 0), "tip": (0, 1), "front_right_top": (0, 2),
    "back_left": (1, 0), "back_right": (1, 2),
    "front_left_bottom": (2, 0), "front_right_bottom": (2, 2),
}  # fmt: skip
_CELLS_PHALANX = {  # 5 sensors on middle / distal phalanges and on the three thumb phalanges
    "tip": (0, 1), "front_left": (1, 0), "front_right": (1, 2), "back_left": (2, 0), "back_right": (2, 2),
}  # fmt: skip
_CELLS_PALM = {  # 8 palm sensors: f* towards the fingers, b* towards the wrist
    "fl": (0, 0), "fm": (0, 1), "fr": (0, 2), "bl": (1, 0), "bm": (1, 1), "br": (1, 2), "b1": (2, 0), "b0": (2, 1),
}  # fmt: skip
_CELLS_METACARPAL = {"front": (1, 1)}  # 1 sensor on the little-finger metacarpal

TACTILE_SHAPE = (3, 32, 32)
N_TOUCH = 92
N_JOINTS = 24
_OBJECTS = ("egg", "block", "pen")
_GYM_ENV_CLASSES = {  # Gymnasium-Robotics classes behind HandManipulate<Obj>_ContinuousTouchSensors-v1
    "egg": "manipulate_egg_touch_sensors:MujocoHandEggTouchSensorsEnv",
    "block": "manipulate_block_touch_sensors:MujocoHandBlockTouchSensorsEnv",
    "pen": "manipulate_pen_touch_sensors:MujocoHandPenTouchSensorsEnv",
}
# Camera (free camera; the palm is at about (1.006, 0.96, 0.14), the object at (1.01, 0.87, 0.17)).
CAMERA = {"lookat": (1.0, 0.9, 0.165), "distance": 0.34, "azimuth": 55.0, "elevation": -35.0}
SUCCESS_THRESHOLD = 0.1  # rad
SUCCESS_BONUS = 100.0


def tactile_cell(sensor_name: str) -> tuple[int, int]:
    """Canvas (row, col) of one touch sensor, e.g. ``"robot0:TS_fftip_tip"`` -> (5, 21).

    The sensor's body is encoded in its name: ``<finger>tip`` = distal, ``<finger>middle``,
    ``<finger>proximal``, ``palm``, ``lfmetacarpal``.
    """
    key = sensor_name.removeprefix("robot0:TS_")
    prefix, _, suffix = key.partition("_")
    if prefix == "palm":
        body, cells = "palm", _CELLS_PALM
    elif prefix == "lfmetacarpal":
        body, cells = "lfmetacarpal", _CELLS_METACARPAL
    elif prefix.endswith("tip"):
        body, cells = prefix[:2] + "distal", _CELLS_PHALANX
    elif prefix.endswith("middle"):
        body, cells = prefix, _CELLS_PHALANX
    elif prefix.endswith("proximal"):
        body, cells = prefix, _CELLS_PHALANX if prefix == "thproximal" else _CELLS_PROXIMAL
    else:
        raise ValueError(f"unknown touch sensor {sensor_name!r}")
    if body not in TACTILE_BLOCKS or suffix not in cells:
        raise ValueError(f"touch sensor {sensor_name!r} has no place in the tactile layout")
    r0, c0 = TACTILE_BLOCKS[body]
    r, c = cells[suffix]
    return r0 + r, c0 + c


def symlog(x: np.ndarray) -> np.ndarray:
    """sign(x) * log(1 + |x|), elementwise (the paper's tactile post-processing)."""
    return np.sign(x) * np.log1p(np.abs(x))


# ---------------------------------------------------------------------------------------------
# Quaternion helpers (MuJoCo convention: w, x, y, z).
# ---------------------------------------------------------------------------------------------
def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_z(angle: float) -> np.ndarray:
    """Rotation by ``angle`` rad about the world z axis."""
    return np.array([math.cos(angle / 2.0), 0.0, 0.0, math.sin(angle / 2.0)])


def quat_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad, in [0, pi]) of the rotation between unit quaternions a and b (q ~ -q)."""
    dot = abs(float(np.dot(a, b))) / (np.linalg.norm(a) * np.linalg.norm(b))
    return 2.0 * math.acos(min(1.0, dot))


def quat_z_axis(q: np.ndarray) -> np.ndarray:
    """The body z axis (third column of the rotation matrix) of unit quaternion q."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def axis_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad) between the body z axes of a and b (the pen's long axis)."""
    return math.acos(float(np.clip(quat_z_axis(a) @ quat_z_axis(b), -1.0, 1.0)))


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------
def _check_number(name: str, value: Any, lo: float, hi: float, *, integer: bool = False) -> None:
    kind = numbers.Integral if integer else numbers.Real
    if isinstance(value, bool) or not isinstance(value, kind) or not (lo <= value <= hi):
        what = "an integer" if integer else "a number"
        raise ValueError(f"option {name}={value!r} is invalid: must be {what} in [{lo}, {hi}]")
    if not integer and not math.isfinite(value):
        raise ValueError(f"option {name}={value!r} is invalid: must be finite, in [{lo}, {hi}]")


@dataclass(frozen=True)
class HandTaskConfig:
    """One Shadow-hand rotation task; every field is validated in ``__post_init__``."""

    object: str = "egg"
    """which object: egg | block | pen"""
    image_size: int = 64
    """camera frame height = width in pixels, in [16, 512] (vitas.envs.options)"""
    noise: float = 0.0
    """Gaussian noise level on rgb and tactile (vitas.envs.wrappers.ObservationNoise), in [0, 1]"""
    render_camera: bool = True
    """False: physics-only benchmarking mode (rgb all zeros, nothing rendered)"""
    max_episode_steps: int = 100
    """episode length (truncation), in [1, 100000] (vitas.envs.options)"""
    target_angle: float = math.pi / 2
    """fixed goal: rotation about world z (rad, counter-clockwise seen from above), in [-pi, pi]"""
    random_target: bool = False
    """draw the goal angle each reset from U(-angle_range, angle_range) and show it in proprio"""
    angle_range: float = math.pi
    """half-width (rad) of the random goal-angle range, in [0.1, pi]"""

    def __post_init__(self) -> None:
        if self.object not in _OBJECTS:
            raise ValueError(f"object={self.object!r} is invalid: must be one of {_OBJECTS}")
        check_common_options(
            self.image_size, self.noise, self.render_camera, self.max_episode_steps
        )
        _check_number("target_angle", self.target_angle, -math.pi, math.pi)
        if not isinstance(self.random_target, bool):
            raise ValueError(
                f"random_target={self.random_target!r} is invalid: must be True or False"
            )
        _check_number("angle_range", self.angle_range, 0.1, math.pi)


# ---------------------------------------------------------------------------------------------
# Environment
# ---------------------------------------------------------------------------------------------
class ShadowHandRotateEnv(gym.Env):
    """A Shadow-hand rotation task in the vitas observation contract (see the module docstring).

    Action: Box(-1, 1, (20,)) absolute joint-position targets, mapped linearly onto each actuator's
    control range (Gymnasium-Robotics' ``relative_control=False``).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 25}
    tactile_channels: int = 3
    tactile_scale: float = float(np.log(2.0))  # a firm 1 N zone contact after symlog (noise unit)

    def __init__(self, config: HandTaskConfig) -> None:
        import importlib

        import mujoco

        mod_name, cls_name = _GYM_ENV_CLASSES[config.object].split(":")
        _import_gymnasium_robotics()
        module = importlib.import_module(
            f"gymnasium_robotics.envs.shadow_dexterous_hand.{mod_name}"
        )
        kwargs: dict[str, Any] = {
            "target_position": "ignore",  # rotation-only success
            "target_rotation": "z",  # only steers goal sampling, which is replaced below
            "touch_get_obs": "sensordata",  # continuous touch readings (N)
            "reward_type": "dense",
        }
        if config.object != "pen":  # the pen class already fixes this to False
            kwargs["randomize_initial_rotation"] = False
        self._mj = mujoco
        self.config = config
        self.render_mode = "rgb_array"
        self._sim = getattr(module, cls_name)(**kwargs)
        # Gymnasium-Robotics calls _sample_goal() at the end of reset(), after the object settled.
        self._sim._sample_goal = self._sample_goal
        self.model, self.data = self._sim.model, self._sim.data
        m = self.model

        jids = [j for j in range(m.njnt) if m.joint(j).name.startswith("robot0:")]
        if len(jids) != N_JOINTS:
            raise RuntimeError(f"expected {N_JOINTS} hand joints, found {len(jids)}")
        self._qpos_idx = np.array([m.jnt_qposadr[j] for j in jids])
        self._qvel_idx = np.array([m.jnt_dofadr[j] for j in jids])
        obj = m.joint("object:joint").id
        self._obj_qpos = int(m.jnt_qposadr[obj])
        self._obj_qvel = int(m.jnt_dofadr[obj])

        names = [m.sensor(i).name for i in range(m.nsensor)]
        touch = [i for i, n in enumerate(names) if n.startswith("robot0:TS_")]
        if len(touch) != N_TOUCH:
            raise RuntimeError(f"expected {N_TOUCH} touch sensors, found {len(touch)}")
        self.touch_sensor_names = [names[i] for i in touch]
        self._touch_adr = np.array([m.sensor_adr[i] for i in touch])
        cells = [tactile_cell(n) for n in self.touch_sensor_names]
        if len(set(cells)) != N_TOUCH:
            raise RuntimeError("two touch sensors share a tactile cell")
        # Flat index into the [3, 32, 32] canvas, channel 0 (normal force).
        self._touch_flat = np.array([r * 32 + c for r, c in cells])

        d_prop = 2 * N_JOINTS + (1 if config.random_target else 0)
        s = config.image_size
        self.action_space = gym.spaces.Box(-1.0, 1.0, (20,), np.float32)
        self.observation_space = gym.spaces.Dict(
            {
                "rgb": gym.spaces.Box(0, 255, (s, s, 3), np.uint8),
                "tactile": gym.spaces.Box(-np.inf, np.inf, TACTILE_SHAPE, np.float32),
                "proprio": gym.spaces.Box(-np.inf, np.inf, (d_prop,), np.float32),
            }
        )

        # Rendering: built lazily (physics-only mode never opens a GL context).
        self._renderer = None
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._cam.lookat[:] = CAMERA["lookat"]
        self._cam.distance = CAMERA["distance"]
        self._cam.azimuth = CAMERA["azimuth"]
        self._cam.elevation = CAMERA["elevation"]
        self._vopt = mujoco.MjvOption()
        self._vopt.sitegroup[:] = 0  # no touch / target / object sites in the image
        self._vopt.geomgroup[:] = 0
        self._vopt.geomgroup[0] = 1  # floor + object
        self._vopt.geomgroup[1] = 1  # hand visual meshes (group 2: transparent goal object, hidden)
        m.vis.quality.offsamples = 0  # no multisampling: the main cost on a software renderer
        # The forearm's visual mesh holds 18.7k of the hand's 34k triangles: draw its 906-triangle
        # convex hull (the forearm's collision mesh) instead, same silhouette, ~2x faster frames.
        # V_forearm is visual only (no collisions, no mass after compile), so physics is unchanged.
        vis, col = m.geom("robot0:V_forearm").id, m.geom("robot0:C_forearm").id
        if m.geom_contype[vis] == 0 and m.geom_conaffinity[vis] == 0 and m.geom_dataid[col] >= 0:
            m.geom_dataid[vis] = m.geom_dataid[col]
            m.geom_pos[vis] = m.geom_pos[col]
            m.geom_quat[vis] = m.geom_quat[col]
        m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), s)
        m.vis.global_.offheight = max(int(m.vis.global_.offheight), s)

        self._goal_angle = float(config.target_angle)
        self._goal = np.zeros(7)
        self._t = 0

    # ------------------------------------------------------------------ goal / success
    def _sample_goal(self) -> np.ndarray:
        """Goal pose [x, y, z, qw, qx, qy, qz] = (start position, R_z(theta) * start orientation)."""
        q = self.data.qpos[self._obj_qpos : self._obj_qpos + 7].copy()
        quat = quat_mul(quat_z(self._goal_angle), q[3:] / np.linalg.norm(q[3:]))
        return np.concatenate([q[:3], quat])

    @property
    def goal(self) -> np.ndarray:
        """The current goal pose [x, y, z, qw, qx, qy, qz] (a copy)."""
        return self._goal.copy()

    @property
    def goal_angle(self) -> float:
        """This episode's goal rotation about world z (rad)."""
        return self._goal_angle

    def rotation_error(self) -> float:
        """d_rot (rad) of the object's current orientation to the goal (see the module docstring)."""
        q = self.data.qpos[self._obj_qpos + 3 : self._obj_qpos + 7]
        if self.config.object == "pen":
            return axis_angle(q, self._goal[3:])
        return quat_angle(q, self._goal[3:])

    def object_pose(self) -> np.ndarray:
        """The object's current pose [x, y, z, qw, qx, qy, qz] (a copy)."""
        return self.data.qpos[self._obj_qpos : self._obj_qpos + 7].copy()

    def set_object_pose(
        self, pos: np.ndarray | None = None, quat: np.ndarray | None = None
    ) -> None:
        """Place the object (position and/or orientation), at rest, and recompute the state
        (``mj_forward``: contacts and touch sensors included)."""
        a = self._obj_qpos
        if pos is not None:
            self.data.qpos[a : a + 3] = pos
        if quat is not None:
            self.data.qpos[a + 3 : a + 7] = np.asarray(quat) / np.linalg.norm(quat)
        self.data.qvel[self._obj_qvel : self._obj_qvel + 6] = 0.0
        self._mj.mj_forward(self.model, self.data)

    def evaluate(self) -> tuple[float, float, bool]:
        """(reward, d_rot, success) of the current state: reward = -d_rot + 100 * success."""
        d_rot = self.rotation_error()
        success = d_rot < SUCCESS_THRESHOLD
        return -d_rot + SUCCESS_BONUS * float(success), d_rot, bool(success)

    # ------------------------------------------------------------------ observations
    def touch_readings(self) -> np.ndarray:
        """The 92 raw touch readings (N) in ``touch_sensor_names`` order, float64 [92]."""
        return self.data.sensordata[self._touch_adr].copy()

    def tactile(self) -> np.ndarray:
        """The tactile canvas float32 [3, 32, 32] of the current sensor data (symlog, channel 0)."""
        canvas = np.zeros(TACTILE_SHAPE, np.float32)
        canvas.reshape(-1)[self._touch_flat] = symlog(self.data.sensordata[self._touch_adr])
        return canvas

    def proprio(self) -> np.ndarray:
        """float32 [48] joint positions + velocities (+ [goal angle] for the random-target task)."""
        parts = [self.data.qpos[self._qpos_idx], self.data.qvel[self._qvel_idx]]
        if self.config.random_target:
            parts.append(np.array([self._goal_angle]))
        return np.concatenate(parts).astype(np.float32)

    def render(self) -> np.ndarray:
        """The camera frame uint8 [H, W, 3] of the current state."""
        if self._renderer is None:
            s = self.config.image_size
            self._renderer = create_renderer(self.model, s, s)  # RuntimeError with a GL hint
            self._renderer.scene.flags[self._mj.mjtRndFlag.mjRND_SHADOW] = 0
            self._renderer.scene.flags[self._mj.mjtRndFlag.mjRND_REFLECTION] = 0
            self._renderer.scene.flags[self._mj.mjtRndFlag.mjRND_SKYBOX] = 0
        self._renderer.update_scene(self.data, self._cam, self._vopt)
        return self._renderer.render()

    def _obs(self) -> dict[str, np.ndarray]:
        s = self.config.image_size
        rgb = self.render() if self.config.render_camera else np.zeros((s, s, 3), np.uint8)
        return {"rgb": rgb, "tactile": self.tactile(), "proprio": self.proprio()}

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if self.config.random_target:
            r = self.config.angle_range
            self._goal_angle = float(self.np_random.uniform(-r, r))
        # Clear solver warm-start / controls so that a seed fully determines the episode.
        self._mj.mj_resetData(self.model, self.data)
        # Gymnasium-Robotics reset: hand at rest, object placed with 5 mm position noise,
        # 10 settling steps (retried until the object is on the palm), then our _sample_goal.
        self._sim.reset(seed=int(self.np_random.integers(2**31 - 1)))
        self._goal = np.asarray(self._sim.goal, dtype=np.float64).copy()
        self._t = 0
        _, d_rot, success = self.evaluate()
        info = {"is_success": success, "rot_error": d_rot, "goal_angle": self._goal_angle}
        return self._obs(), info

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (20,):
            raise ValueError(f"action must have shape (20,), got {a.shape}")
        self._sim._set_action(np.clip(a, -1.0, 1.0))  # joint-position targets -> data.ctrl
        self._mj.mj_step(self.model, self.data, nstep=self._sim.n_substeps)
        self._t += 1
        reward, d_rot, success = self.evaluate()
        truncated = self._t >= self.config.max_episode_steps
        info = {"is_success": success, "rot_error": d_rot, "goal_angle": self._goal_angle}
        return self._obs(), float(reward), False, truncated, info

    def close(self) -> None:
        release_renderer(getattr(self, "_renderer", None))
        self._renderer = None
        self._sim.close()
        super().close()


def benchmark(task: str, steps: int = 1000, seed: int = 0, **options: Any) -> dict[str, float]:
    """Steps per second of one environment of ``task`` under uniform random actions.

    Resets (at each episode end) are included in the timing, environment creation is not.
    Returns {"steps_per_s", "ms_per_step", "cpu_steps_per_s", "steps"}; ``cpu_steps_per_s`` divides
    by this process's CPU time (all its threads, the renderer's included), which is what the
    wall-clock figure would be on an otherwise idle core when other programs load the machine.
    """
    import time

    env = make(task, **options)
    try:
        rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            *_, terminated, truncated, _ = env.step(rng.uniform(-1.0, 1.0, 20))
            if terminated or truncated:
                env.reset()
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
    finally:
        env.close()
    return {
        "steps_per_s": steps / dt,
        "ms_per_step": 1e3 * dt / steps,
        "cpu_steps_per_s": steps / max(dc, 1e-9),
        "steps": float(steps),
    }


# ---------------------------------------------------------------------------------------------
# Factories and registration
# ---------------------------------------------------------------------------------------------
def make_hand_env(**options: Any) -> gym.Env:
    """Build a Shadow-hand task from ``HandTaskConfig`` fields; wraps ObservationNoise if noise > 0."""
    config = HandTaskConfig(**options)
    env: gym.Env = ShadowHandRotateEnv(config)
    if config.noise > 0:
        env = ObservationNoise(env, level=config.noise)
    return env


def make_egg_rotate(**options: Any) -> gym.Env:
    return make_hand_env(object="egg", **options)


def make_block_rotate(**options: Any) -> gym.Env:
    return make_hand_env(object="block", **options)


def make_pen_rotate(**options: Any) -> gym.Env:
    return make_hand_env(object="pen", **options)


def make_pen_rotate_random(**options: Any) -> gym.Env:
    return make_hand_env(object="pen", random_target=True, **options)


_COMMON = {"image_size": 64, "noise": 0.0, "render_camera": True, "max_episode_steps": 100}
_FIXED = {**_COMMON, "target_angle": math.pi / 2}

register_task(
    "egg-rotate",
    "vitas.envs.hand:make_egg_rotate",
    _FIXED,
    "Shadow hand turns an egg by a fixed angle (default +pi/2) about the vertical; 92 touch sensors",
    family="hand",
)
register_task(
    "block-rotate",
    "vitas.envs.hand:make_block_rotate",
    _FIXED,
    "Shadow hand turns a block by a fixed angle (default +pi/2) about the vertical; 92 touch sensors",
    family="hand",
)
register_task(
    "pen-rotate",
    "vitas.envs.hand:make_pen_rotate",
    _FIXED,
    "Shadow hand turns a pen by a fixed angle (default +pi/2) about the vertical; 92 touch sensors",
    family="hand",
)
register_task(
    "pen-rotate-random",
    "vitas.envs.hand:make_pen_rotate_random",
    {**_COMMON, "angle_range": math.pi},
    "Pen Rotate with a goal angle drawn from U(-angle_range, angle_range) each reset (in proprio)",
    family="hand",
)
