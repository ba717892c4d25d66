"""Mobile Catch (task ``mobile-catch``): Catch It! (Zhang et al. 2024, "Learning to Catch in
Flight with Mobile Dexterous Hands"; released code hang0610/Catch_It, env ``DcmmVecEnv``, task
"Catching") rebuilt on raw MuJoCo from robosuite's assets, with the paper's hand tactile layout.
The scene (robot, objects, pads, canvas layout) is ``vitas.envs.mobile_catch_scene``; the numbers
and every difference from Catch It! are in docs/envs.md, "Mobile Catch".

* Robot: Omron mobile base on x/y slides + xArm7 + Inspire right hand (6 synergies of its 12
  joints). One env step = ``FRAME_SKIP`` = 20 physics steps of 2 ms = 40 ms (Catch It!:
  ``steps_per_policy`` 20 at 2 ms).
* Action: Box(-1, 1, (12,)), Catch It!'s layout and scales (its ``action_catch_denorm``):
  [0:2]  base velocity target (world x, y = the base's side / forward axes), x ``BASE_SPEED``
         (1.5 m/s);
  [2:5]  palm-centre position delta (world x, y, z) x ``ARM_STEP`` (0.025 m per step), solved
         for the arm joints by damped-least-squares IK (a step whose IK fails is not applied);
  [5]    palm rotation about the vertical x ``ARM_STEP`` rad per step (Catch It!'s 4th arm
         action, a rotation about the arm base's z axis);
  [6:12] hand synergy deltas (index, middle, ring, little, thumb flexion, thumb rotation), each
         synergy's closure in [0, 1] changes by ``HAND_STEP`` (0.1) x action per step.
* Throw (Catch It!'s ``random_object_pose``): start x ~ U(-0.5, 0.5), y ~ U(2.2, 2.5), height
  U(0.7, 1.0) or U(1.0, 1.6) (each half the time); speed r ~ U(1, 2) at heading alpha ~
  U(5/12, 7/12) pi: vx = r cos(alpha), vy = -r sin(alpha) (-0.4 more if y > 2.25), vz ~
  U(2.0, 2.5) (+1 if the start is below 1 m). The object hangs still at its start for
  U(0.5, 0.75) s, then flies ballistically (no drag). Object: one of Catch It!'s five shapes,
  mass U(0.035, 0.075) kg, turned about y by U(0, pi).
* Termination (Catch It!): the object touches anything but the hand (floor, arm, base), or it
  came within ``STAGE_DIST`` (0.25 m) of the palm and left that range again. Truncation after
  ``max_episode_steps`` = 63 steps (Catch It!: env time > 2.5 s).
* Success (Catch It!: the episode reaches its time limit without termination, i.e. the object is
  in the hand at 2.5 s): ``info["is_success"]`` = the object has touched the hand, and nothing
  else, at the end of each of the last ``hold_steps`` (15, 0.6 s) steps. Any held-to-the-end
  catch lasts >= 19 steps (the object reaches the robot by ~1.8 s), so the flag at the last step
  is Catch It!'s success.
* Reward: Catch It!'s two-stage catching reward (``DcmmVecEnv.compute_reward``), see ``_reward``.
* Observation: rgb [64, 64, 3] uint8 from the fixed world camera ``cam``; tactile [3, 32, 32]
  float32, 17 pads of 3x3 taxels (normal, shear_x, shear_y; symlog newtons) in the canvas of
  ``mobile_catch_scene.TACTILE_BLOCKS``; proprio float32 [32] (``object_state=False``: [26]):
  base x, y (m) | base velocity x, y | palm centre relative to the arm base (m) | palm quaternion
  (w, x, y, z) | palm velocity relative to the base | 12 hand joint angles (rad, ``HAND_JOINTS``)
  | object position relative to the arm base | object velocity relative to the base.
  Palm and object velocities are finite differences over the step, as in Catch It! (the base's
  is its slide joints' velocity). The object's
  position and velocity are in Catch It!'s policy observation too (estimated on the real robot
  from its depth camera); ``object_state=False`` leaves them out (vision must find the object).
"""

from __future__ import annotations

import functools
import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from vitas._gl import create_renderer, release_renderer
from vitas.config import check, check_int, split_names
from vitas.envs import mobile_catch_scene as S
from vitas.envs.options import check_common_options
from vitas.envs.registry import register_task
from vitas.envs.tactile import TactileReader
from vitas.envs.wrappers import ObservationNoise

TIMESTEP = 0.002
FRAME_SKIP = 20  # 40 ms per env step (25 Hz)
MAX_STEPS = 63  # Catch It!: truncated once env time > 2.5 s
BASE_SPEED = 1.5  # m/s per unit action (Catch It!'s base action scale)
ARM_STEP = 0.025  # m (and rad) per step per unit action (Catch It!'s arm action scale)
HAND_STEP = 0.1  # synergy closure per step per unit action
HAND_ACT_RAD = 0.15  # Catch It!'s hand action scale (rad), used in the control penalty
STAGE_DIST = 0.25  # m: Catch It!'s distance_thresh (tracking -> grasping stage)
HOLD_STEPS = 15
OBJECT_MASS_RANGE = (0.035, 0.075)  # kg (Catch It!'s object_mass)
STATIC_RANGE = (0.5, 0.75)  # s: the object hangs still before the throw (Catch It!'s object_static)
# Catch It!'s reward weights (DcmmCfg.reward_weights, task "Catching")
W_EE_POS, W_PRECISION, W_ORIENT, W_TOUCH, W_STABILITY = 10.0, 10.0, 1.0, 0.1, 20.0
W_CTRL = {"base": 0.2, "arm": 1.0, "hand": 0.2}
W_COLLISION, W_CONSTRAINT = -10.0, -1.0
# home pose: palm centre in front of the arm base, palm normal up and toward the thrower
HOME_PALM = (0.0, 0.55, 1.0)  # world, with the base at the origin
HOME_NORMAL = (0.2, 0.55, 0.81)
HOME_FINGERS = (0.0, 1.0, 0.0)  # fingers point forward (projected normal to the palm)
IK_ITERS, IK_DAMP, IK_TOL_POS, IK_TOL_ROT = 8, 0.05, 0.003, 0.03
DEFAULTS: dict[str, Any] = {
    "image_size": 64,
    "noise": 0.0,
    "render_camera": True,
    "max_episode_steps": MAX_STEPS,
    "objects": "all",
    "object_state": True,
    "hold_steps": HOLD_STEPS,
}


def _objects(value: Any) -> tuple[str, ...]:
    v = split_names(value, S.OBJECT_SHAPES)
    ok = isinstance(v, (tuple, list)) and len(v) > 0 and len(set(v)) == len(v)
    ok = ok and all(isinstance(x, str) and x in S.OBJECT_SHAPES for x in v)
    check(ok, "option objects", value,
          f'"all" or a non-empty tuple of distinct names from {S.OBJECT_SHAPES}')  # fmt: skip
    return tuple(v)


def _validate(options: dict[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(options) - set(DEFAULTS))
    if unknown:
        raise ValueError(f"unknown option(s) {unknown} for mobile-catch; valid: {sorted(DEFAULTS)}")
    o = {**DEFAULTS, **options}
    o.update(check_common_options(o["image_size"], o["noise"], o["render_camera"],
                                  o["max_episode_steps"]))  # fmt: skip
    o["objects"] = _objects(o["objects"])
    v = o["object_state"]
    check(isinstance(v, (bool, np.bool_)), "option object_state", v, "True | False")
    o["object_state"] = bool(v)
    h = o["hold_steps"]
    o["hold_steps"] = check_int("option hold_steps", h.item() if isinstance(h, np.generic) else h,
                                1, 1000)  # fmt: skip
    return o


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _palm_frame(normal: Any, fingers: Any) -> np.ndarray:
    """Palm body rotation (columns x, y, z) with palm normal (-x) = ``normal`` and the fingers
    (-y) along ``fingers`` (made orthogonal to the normal)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    f = np.asarray(fingers, float) - n * (n @ np.asarray(fingers, float))
    f /= np.linalg.norm(f)
    x, y = -n, -f
    return np.stack([x, y, np.cross(x, y)], 1)


class _IK:
    """Damped-least-squares IK of the palm centre site (position + orientation) over the 7 arm
    joints, on its own MjData (the simulation's data is not touched)."""

    def __init__(self, model: Any) -> None:
        import mujoco

        self.mj, self.m = mujoco, model
        self.d = mujoco.MjData(model)
        self.site = int(model.site("palm_centre").id)
        jids = [int(model.joint(j).id) for j in S.ARM_JOINTS]
        self.qadr = np.array([model.jnt_qposadr[j] for j in jids])
        self.vadr = np.array([model.jnt_dofadr[j] for j in jids])
        self.lo, self.hi = model.jnt_range[jids, 0].copy(), model.jnt_range[jids, 1].copy()
        self.jp, self.jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Palm centre position and rotation for arm joints q, base at the origin."""
        self.d.qpos[self.qadr] = q
        self.mj.mj_kinematics(self.m, self.d)
        return self.d.site_xpos[self.site].copy(), self.d.site_xmat[self.site].reshape(3, 3).copy()

    def solve(self, q0: np.ndarray, pos: np.ndarray, rot: np.ndarray, iters: int = IK_ITERS
              ) -> tuple[np.ndarray, bool]:  # fmt: skip
        """Joint angles reaching (pos, rot) from q0, and whether they are within tolerance."""
        mj, q = self.mj, q0.copy()
        qe, er = np.zeros(4), np.zeros(3)
        for _ in range(iters + 1):
            p, r = self.fk(q)
            ep = pos - p
            mj.mju_mat2Quat(qe, (rot @ r.T).ravel())
            mj.mju_quat2Vel(er, qe, 1.0)
            if np.linalg.norm(ep) < IK_TOL_POS and np.linalg.norm(er) < IK_TOL_ROT:
                return q, True
            mj.mj_comPos(self.m, self.d)
            mj.mj_jacSite(self.m, self.d, self.jp, self.jr, self.site)
            jac = np.vstack([self.jp[:, self.vadr], self.jr[:, self.vadr]])
            a = jac @ jac.T + IK_DAMP**2 * np.eye(6)
            mj.mju_cholFactor(a, 0.0)  # MuJoCo's small dense solver: no BLAS threads
            x = np.zeros(6)
            mj.mju_cholSolve(x, a, np.concatenate([ep, er]))
            q = np.clip(q + jac.T @ x, self.lo, self.hi)
        return q, False


@functools.lru_cache(maxsize=4)
def home_arm_pose() -> tuple[float, ...]:
    """Arm joint angles of the home pose (``HOME_PALM``, ``HOME_NORMAL``), found once by IK from
    a few seeds; cached per process."""
    spec, _ = S.build_spec(pads=False)
    ik = _IK(spec.compile())
    target = _palm_frame(HOME_NORMAL, HOME_FINGERS)
    seeds = [np.array([0.9, 1.5, -1.5, 1.6, -0.4, 2.5, 1.3])]
    rng = np.random.default_rng(0)
    seeds += [rng.uniform(np.maximum(ik.lo, -3), np.minimum(ik.hi, 3)) for _ in range(12)]
    for q0 in seeds:
        q, ok = ik.solve(q0, np.asarray(HOME_PALM, float), target, iters=300)
        if ok:
            return tuple(float(x) for x in q)
    raise RuntimeError("mobile-catch: no IK solution for the home pose")


class MobileCatchEnv(gym.Env):
    """Catch It!'s catching task on MuJoCo (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 25}
    tactile_channels: int = 3

    def __init__(self, image_size: int = 64, render_camera: bool = True,
                 max_episode_steps: int = MAX_STEPS, objects: tuple[str, ...] = S.OBJECT_SHAPES,
                 object_state: bool = True, hold_steps: int = HOLD_STEPS) -> None:  # fmt: skip
        import mujoco

        self._mj = mujoco
        self.image_size, self.render_camera = int(image_size), bool(render_camera)
        self.max_episode_steps, self.hold_steps = int(max_episode_steps), int(hold_steps)
        self.objects, self.object_state = tuple(objects), bool(object_state)
        self.render_mode = "rgb_array"
        spec, self.pads = S.build_spec()
        self.model = m = spec.compile()
        self.data = mujoco.MjData(m)
        self.reader = TactileReader(m, self.pads)
        self.tactile_scale: float = self.reader.reference_value  # a firm contact (noise unit)
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)  # tactile read on demand
        self._ik = _IK(m)
        self._home_q = np.asarray(home_arm_pose())
        self._home_palm = self._ik.fk(self._home_q)[0]
        self._arm_q = self._ik.qadr
        self._arm_u = np.array([m.actuator(f"act_{j}").id for j in S.ARM_JOINTS])
        self._hand_q = np.array([m.joint(j).qposadr[0] for j in S.HAND_JOINTS])
        self._hand_u = np.array([m.actuator(f"act_{j}").id for j in S.HAND_JOINTS])
        self._hand_hi = m.jnt_range[[m.joint(j).id for j in S.HAND_JOINTS], 1].copy()
        # synergy k drives the joints syn_mask[k] (closure c_k -> target c_k * upper limit)
        self._syn = np.zeros((len(S.SYNERGIES), len(S.HAND_JOINTS)))
        for k, (_, joints) in enumerate(S.SYNERGIES):
            for j in joints:
                self._syn[k, S.HAND_JOINTS.index(j)] = 1.0
        self._base_q = np.array([m.joint("base_x").qposadr[0], m.joint("base_y").qposadr[0]])
        self._base_v = np.array([m.joint("base_x").dofadr[0], m.joint("base_y").dofadr[0]])
        self._base_u = np.array([m.actuator("act_base_x").id, m.actuator("act_base_y").id])
        self._palm_site = self._ik.site
        self._arm_base = int(m.body("arm_base").id)
        self._obj_body = {s: int(m.body(f"obj_{s}").id) for s in S.OBJECT_SHAPES}
        self._obj_geom = {s: int(m.geom(f"obj_{s}").id) for s in S.OBJECT_SHAPES}
        self._obj_qadr = {s: int(m.joint(f"obj_{s}_free").qposadr[0]) for s in S.OBJECT_SHAPES}
        self._obj_vadr = {s: int(m.joint(f"obj_{s}_free").dofadr[0]) for s in S.OBJECT_SHAPES}
        self._obj_inertia = {s: m.body_inertia[b].copy() for s, b in self._obj_body.items()}
        hand_bodies = {b for b in range(m.nbody) if m.body(b).name.startswith("hand_")}
        self._geom_hand = np.array([m.geom_bodyid[g] in hand_bodies for g in range(m.ngeom)])
        base_bodies = {int(m.body("mc_base").id), int(m.body("mc_wheeled").id)}
        self._geom_base = np.array([m.geom_bodyid[g] in base_bodies for g in range(m.ngeom)])
        self._pad_flat = self._canvas_index()

        d_prop = 32 if self.object_state else 26
        s = self.image_size
        self.action_space = gym.spaces.Box(-1.0, 1.0, (12,), np.float32)
        self.observation_space = gym.spaces.Dict({
            "rgb": gym.spaces.Box(0, 255, (s, s, 3), np.uint8),
            "tactile": gym.spaces.Box(-np.inf, np.inf, S.TACTILE_SHAPE, np.float32),
            "proprio": gym.spaces.Box(-np.inf, np.inf, (d_prop,), np.float32),
        })  # fmt: skip
        self._renderer = None
        self._scene_opt = None
        if self.render_camera:
            m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), s)
            m.vis.global_.offheight = max(int(m.vis.global_.offheight), s)
            self._renderer = create_renderer(m, s, s)
            for flag in ("mjRND_SHADOW", "mjRND_REFLECTION", "mjRND_SKYBOX"):
                self._renderer.scene.flags[getattr(mujoco.mjtRndFlag, flag)] = False
            opt = mujoco.MjvOption()
            opt.geomgroup[:] = [1, 1, 1, 0, 0, 0]
            opt.sitegroup[:] = [0] * 6
            self._scene_opt = opt
        self._shape = self.objects[0]
        self.throw: dict[str, Any] = {}
        self._reset_state()

    def _canvas_index(self) -> np.ndarray:
        """Flat canvas index [P * 9] of each pad's taxels (pad order, row-major 3x3)."""
        idx = []
        for p in self.pads:
            r0, c0 = S.TACTILE_BLOCKS[p.name]
            rr, cc = np.meshgrid(np.arange(3) + r0, np.arange(3) + c0, indexing="ij")
            idx.append((rr * 32 + cc).ravel())
        return np.concatenate(idx)

    def _reset_state(self) -> None:
        self._steps = 0
        self._syn_c = np.zeros(len(S.SYNERGIES))
        self._q_target = self._home_q.copy()
        self._released = False
        self._stage = "tracking"
        self._terminated = False
        self._held_steps = 0
        self._touch_prev = False
        self._catch_time = 0.0
        self._t0 = 0.0
        self._ik_ok = True

    # ---------------------------------------------------------------- state
    @property
    def object_shape(self) -> str:
        return self._shape

    @property
    def env_time(self) -> float:
        """Seconds since reset."""
        return float(self.data.time - self._t0)

    @property
    def released(self) -> bool:
        return self._released

    @property
    def stage(self) -> str:
        """Catch It!'s stage: "tracking" until the object comes within 0.25 m of the palm,
        then "grasping"."""
        return self._stage

    def object_pos(self) -> np.ndarray:
        a = self._obj_qadr[self._shape]
        return self.data.qpos[a : a + 3].copy()

    def object_vel(self) -> np.ndarray:
        a = self._obj_vadr[self._shape]
        return self.data.qvel[a : a + 3].copy()

    def object_mass(self) -> float:
        return float(self.model.body_mass[self._obj_body[self._shape]])

    def object_geom(self) -> int:
        return self._obj_geom[self._shape]

    def palm_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._palm_site].copy()

    def palm_normal(self) -> np.ndarray:
        """Unit normal of the palm face (out of the palm, world frame)."""
        return -self.data.site_xmat[self._palm_site].reshape(3, 3)[:, 0].copy()

    def base_pos(self) -> np.ndarray:
        return self.data.qpos[self._base_q].copy()

    def palm_target(self) -> np.ndarray:
        """Where the arm's IK target puts the palm centre (world, for the current base)."""
        p, _ = self._ik.fk(self._q_target)
        return p + np.array([*self.base_pos(), 0.0])

    def hand_geoms(self) -> np.ndarray:
        """Bool [ngeom]: geoms of the hand (links and pads)."""
        return self._geom_hand.copy()

    def contacts(self) -> tuple[bool, bool, bool]:
        """(object touches the hand, touches anything else, touches the base) right now."""
        if self.data.ncon == 0:
            return False, False, False
        g = self.data.contact.geom  # [ncon, 2]
        hit = g == self._obj_geom[self._shape]
        rows = hit[:, 0] | hit[:, 1]
        if not rows.any():
            return False, False, False
        other = np.where(hit[rows, 0], g[rows, 1], g[rows, 0])
        hand = self._geom_hand[other]
        return bool(hand.any()), not bool(hand.all()), bool(self._geom_base[other].any())

    def held(self) -> bool:
        """The object touches the hand and nothing else (and the episode has not failed)."""
        hand, other, _ = self.contacts()
        return hand and not other and not self._terminated

    # ---------------------------------------------------------------- gym API
    def _activate(self, shape: str, mass: float) -> None:
        """Model side of a reset: the active object collides, is drawn and gets its mass (its
        inertia scaled with it); the others stay parked (``qpos0``), not drawn, not colliding.
        Every object floats (gravity compensated) until the throw. ``mj_setConst`` then updates
        what MuJoCo derives from the masses (a changed ``body_mass`` alone leaves the free body's
        mass matrix at the compiled mass)."""
        m = self.model
        for s, g in self._obj_geom.items():
            b = self._obj_body[s]
            active = s == shape
            m.geom_contype[g], m.geom_conaffinity[g] = S.OBJ_BITS if active else (0, 0)
            m.geom_group[g] = 0 if active else S.HIDDEN_GROUP
            m.body_gravcomp[b] = 1.0
            if active:
                m.body_mass[b] = mass
                m.body_inertia[b] = self._obj_inertia[s] * (mass / S.OBJECT_MASS)
        self._mj.mj_setConst(m, self.data)

    def _sample_throw(self, rng: np.random.Generator) -> dict[str, Any]:
        """Catch It!'s ``random_object_pose`` (same draws, same order of the terms)."""
        x = rng.random() - 0.5
        y = 2.2 + 0.3 * rng.random()
        low = rng.random() >= 0.5
        z = 0.7 + 0.3 * rng.random() if low else 1.0 + 0.6 * rng.random()
        r = 1.0 + rng.random()
        alpha = math.pi * (rng.random() / 6.0 + 5.0 / 12.0)
        vx, vy = r * math.cos(alpha), -r * math.sin(alpha)
        vz = 0.5 * rng.random() + 2.0
        if y > 2.25:
            vy -= 0.4
        if z < 1.0:
            vz += 1.0
        static = rng.uniform(*STATIC_RANGE)
        n_hold = round(static / TIMESTEP)  # the throw happens on a physics step
        turn = rng.random() * math.pi  # Catch It!: a rotation about y by U(0, pi)
        quat = [math.cos(turn / 2), 0.0, math.sin(turn / 2), 0.0]
        return {"pos": np.array([x, y, z]), "vel": np.array([vx, vy, vz]), "quat": np.array(quat),
                "static_time": n_hold * TIMESTEP, "hold_substeps": n_hold}  # fmt: skip

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        mj = self._mj
        super().reset(seed=seed)
        rng = self.np_random
        m, d = self.model, self.data
        opts = dict(options or {})
        shape = self.objects[int(rng.integers(len(self.objects)))]
        mass = float(rng.uniform(*OBJECT_MASS_RANGE))
        throw = self._sample_throw(rng)
        shape = opts.pop("object", None) or shape
        check(shape in S.OBJECT_SHAPES, "reset option object", shape, f"one of {S.OBJECT_SHAPES}")
        for k in ("pos", "vel"):
            if k in opts:
                throw[k] = np.asarray(opts.pop(k), float).reshape(3)
        check(not opts, "reset options", sorted(opts), '"object", "pos", "vel"')
        self._shape = shape
        self._activate(shape, mass)
        mj.mj_resetData(m, d)  # every object at its parking place (qpos0)
        self._reset_state()
        d.qpos[self._arm_q] = self._home_q
        d.ctrl[self._arm_u] = self._home_q
        self._place_object(throw["pos"], throw["quat"], np.zeros(3))
        mj.mj_forward(m, d)
        self._t0 = float(d.time)
        throw["release_time"] = None
        self.throw = throw
        self._prev = self._positions()
        self._dist_prev = float(np.linalg.norm(self.palm_pos() - self.object_pos()))
        return self._obs(), self._info(False)

    def _place_object(self, pos: np.ndarray, quat: np.ndarray, vel: np.ndarray) -> None:
        a, v = self._obj_qadr[self._shape], self._obj_vadr[self._shape]
        self.data.qpos[a : a + 3] = pos
        self.data.qpos[a + 3 : a + 7] = quat
        self.data.qvel[v : v + 6] = 0.0
        self.data.qvel[v : v + 3] = vel

    def _positions(self) -> dict[str, np.ndarray]:
        return {"palm": self.palm_pos() - self.data.xpos[self._arm_base],
                "object": self.object_pos() - self.data.xpos[self._arm_base]}  # fmt: skip

    def _apply_action(self, a: np.ndarray) -> None:
        d = self.data
        d.ctrl[self._base_u] = BASE_SPEED * a[0:2]
        p, r = self._ik.fk(self._q_target)
        q, ok = self._ik.solve(self._q_target, p + ARM_STEP * a[2:5], _rot_z(ARM_STEP * a[5]) @ r)
        self._ik_ok = ok
        if ok:
            self._q_target = q
        d.ctrl[self._arm_u] = self._q_target
        self._syn_c = np.clip(self._syn_c + HAND_STEP * a[6:12], 0.0, 1.0)
        d.ctrl[self._hand_u] = (self._syn_c @ self._syn) * self._hand_hi

    def step(self, action):
        mj = self._mj
        m, d = self.model, self.data
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        if a.shape != (12,):
            raise ValueError(f"action must have shape (12,), got {np.shape(action)}")
        self._apply_action(a)
        th = self.throw
        touch_hand = touch_base = False
        for _ in range(FRAME_SKIP):
            if not self._released:
                elapsed = round((d.time - self._t0) / TIMESTEP)
                if elapsed < th["hold_substeps"]:
                    self._place_object(th["pos"], th["quat"], np.zeros(3))
                else:  # the throw: from the start pose with v0, gravity from now on
                    self._place_object(th["pos"], th["quat"], th["vel"])
                    m.body_gravcomp[self._obj_body[self._shape]] = 0.0
                    th["release_time"] = float(d.time - self._t0)
                    self._released = True
            mj.mj_step(m, d)
            if d.ncon:
                hand, other, base = self.contacts()
                touch_hand |= hand
                touch_base |= base
                if other:  # Catch It!: the object touched something else than the hand
                    self._terminated = True
                    break
        self._steps += 1
        dist = float(np.linalg.norm(self.palm_pos() - self.object_pos()))
        if self._stage == "tracking" and dist < STAGE_DIST:
            self._stage = "grasping"
        elif self._stage == "grasping" and dist >= STAGE_DIST:
            self._terminated = True  # the object left the hand's range
        reward = self._reward(a, dist, touch_hand, touch_base)
        self._dist_prev = dist
        held = self.held()
        self._held_steps = self._held_steps + 1 if held else 0
        obs = self._obs()
        truncated = self._steps >= self.max_episode_steps and not self._terminated
        return obs, float(reward), bool(self._terminated), bool(truncated), self._info(touch_hand)

    def _reward(self, a: np.ndarray, dist: float, touch: bool, touch_base: bool) -> float:
        """Catch It!'s catching reward (two stages), with its weights:
        both stages: 10 (d_prev - d) + touch (0.1 while the object touches the hand) - 10 if the
        object hit the base - 1 if the arm's IK failed;
        tracking: + |cos(object velocity relative to the base, palm normal)| - 0.2 |hand action|;
        grasping: + 10 exp(-50 d^2) + 1 - |(0.2 base action, 1.0 arm action)| + 20 x (seconds
        since the touching began) while touching. d = palm centre - object centre (m); actions in
        Catch It!'s units (m/s, m, rad)."""
        t = self.env_time
        if touch and not self._touch_prev:
            self._catch_time = t
        self._touch_prev = touch
        r = W_EE_POS * (self._dist_prev - dist) + (W_TOUCH if touch else 0.0)
        r += (W_COLLISION if touch_base else 0.0) + (0.0 if self._ik_ok else W_CONSTRAINT)
        if self._stage == "tracking":
            v = self.object_vel() - np.array([*self.data.qvel[self._base_v], 0.0])
            nv = float(np.linalg.norm(v))
            r += W_ORIENT * (abs(float(v @ self.palm_normal())) / nv if nv > 1e-9 else 0.0)
            r -= float(np.linalg.norm(W_CTRL["hand"] * HAND_ACT_RAD * a[6:12]))
        else:
            r += W_PRECISION * math.exp(-50.0 * dist**2) + W_ORIENT
            ctrl = np.concatenate([W_CTRL["base"] * BASE_SPEED * a[0:2],
                                   W_CTRL["arm"] * ARM_STEP * a[2:6]])  # fmt: skip
            r -= float(np.linalg.norm(ctrl))
            if touch:
                r += W_STABILITY * (t - self._catch_time)
        return r

    def _info(self, touch: bool) -> dict[str, Any]:
        return {
            "is_success": bool(self._held_steps >= self.hold_steps and not self._terminated),
            "held_steps": int(self._held_steps),
            "touch": bool(touch),
            "stage": self._stage,
            "object": self._shape,
            "released": self._released,
            "ik_ok": self._ik_ok,
        }

    def tactile(self) -> np.ndarray:
        """The tactile canvas float32 [3, 32, 32] (zeros outside the 17 pads' blocks)."""
        tac = self.reader.read(self.data)  # [17 * 3, 3, 3]
        canvas = np.zeros(S.TACTILE_SHAPE, np.float32)
        vals = tac.reshape(len(self.pads), 3, 9).transpose(1, 0, 2).reshape(3, -1)
        canvas.reshape(3, -1)[:, self._pad_flat] = vals
        return canvas

    def _proprio(self) -> np.ndarray:
        """The proprio vector (module docstring); advances the finite differences."""
        d = self.data
        cur = self._positions()
        dt = TIMESTEP * FRAME_SKIP
        base_v = d.qvel[self._base_v]
        palm_v = (cur["palm"] - self._prev["palm"]) / dt
        q = np.zeros(4)
        self._mj.mju_mat2Quat(q, d.site_xmat[self._palm_site])
        parts = [d.qpos[self._base_q], base_v, cur["palm"], q, palm_v, d.qpos[self._hand_q]]
        if self.object_state:
            parts += [cur["object"], (cur["object"] - self._prev["object"]) / dt]
        self._prev = cur
        return np.concatenate(parts).astype(np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        return {"rgb": self.render(), "tactile": self.tactile(), "proprio": self._proprio()}

    def render(self) -> np.ndarray:
        """The camera frame uint8 [H, W, 3] (all zeros when render_camera=False)."""
        if self._renderer is None:
            return np.zeros((self.image_size, self.image_size, 3), np.uint8)
        self._renderer.update_scene(self.data, camera="cam", scene_option=self._scene_opt)
        return self._renderer.render()

    def scripted_action(self) -> np.ndarray:
        """See the module-level ``scripted_action``."""
        return scripted_action(self)

    def close(self) -> None:
        release_renderer(getattr(self, "_renderer", None))
        self._renderer = None


# ---------------------------------------------------------------------------------------------
# Scripted catcher (reads the simulator state)
# ---------------------------------------------------------------------------------------------
EXPERT_BASE_GAIN = 6.0  # 1/s: base velocity command per metre of error
EXPERT_BASE_LEAD = 0.15  # s: the error is taken at the base's position this far ahead
EXPERT_REACH = 0.15  # m: how far the arm reaches (x, y) past the home pose toward the catch point
EXPERT_RADIUS = 0.6  # aim the palm this fraction of the object's bounding radius below its centre
EXPERT_PRESHAPE = np.array([0.45, 0.45, 0.45, 0.45, 0.0, 0.0])  # synergy closure while waiting
EXPERT_GRASP = np.array([0.7, 0.7, 0.7, 0.7, 0.3, 0.5])  # closure once the object is near
EXPERT_CLOSE_DIST = 0.09  # m: close the hand once the object is this near the palm centre


def predict_catch(env: gym.Env, height: float) -> tuple[np.ndarray, float]:
    """Where the object's centre crosses ``height`` on its way down (world, m) and in how many
    seconds from now, from the throw (before the release) or its current state (in flight,
    ballistic). Apex below ``height``: the apex."""
    e: MobileCatchEnv = env.unwrapped  # type: ignore[assignment]
    g = float(e.model.opt.gravity[2])
    if e.released:
        p, v, wait = e.object_pos(), e.object_vel(), 0.0
    else:
        p, v = e.throw["pos"], e.throw["vel"]
        wait = max(e.throw["static_time"] - e.env_time, 0.0)
    # p_z + v_z t + g t^2 / 2 = height, the later root
    a, b, c = 0.5 * g, v[2], p[2] - height
    disc = b * b - 4 * a * c
    t = -b / (2 * a) if disc < 0 else (-b - math.sqrt(disc)) / (2 * a)
    t = max(t, 0.0)
    return p + v * t + np.array([0.0, 0.0, 0.5 * g * t * t]), wait + t


def scripted_action(env: gym.Env) -> np.ndarray:
    """A state-based catcher: predict where the object comes down through the palm's height,
    drive the base there (the palm at its home pose on the arm), let the arm reach the rest of
    the way (up to ``EXPERT_REACH``), hold the hand pre-shaped (fingers curled, thumb open) and
    close it part-way (``EXPERT_GRASP``: a full closure squeezes the object out) when the object
    is near or touches the hand; once caught (stage "grasping") the base stops. Works on the env or any wrapper. Returns float32 [12]
    in [-1, 1]."""
    e: MobileCatchEnv = env.unwrapped  # type: ignore[assignment]
    act = np.zeros(12)
    home = np.asarray(e._home_palm)  # palm centre at the home pose, base at the origin
    normal = e.palm_normal()
    radius = float(e.model.geom_rbound[e.object_geom()]) * EXPERT_RADIUS
    goal, _ = predict_catch(e, home[2] + radius * normal[2])
    palm_goal = goal - radius * normal
    base, base_v = e.base_pos(), e.data.qvel[e._base_v]
    near = float(np.linalg.norm(e.palm_pos() - e.object_pos())) < EXPERT_CLOSE_DIST
    caught = e.stage == "grasping"
    offset = home.copy()  # the palm relative to the base: home, or reaching toward the goal
    if not caught:  # position loop on the base's predicted position (velocity servo lag)
        err = palm_goal[:2] - home[:2] - (base + EXPERT_BASE_LEAD * base_v)
        act[0:2] = np.clip(EXPERT_BASE_GAIN * err / BASE_SPEED, -1.0, 1.0)
        offset[:2] += np.clip(palm_goal[:2] - base - home[:2], -EXPERT_REACH, EXPERT_REACH)
    # (caught: the base velocity target is 0, the arm goes back to its home pose)
    arm_err = offset + np.array([*base, 0.0]) - e.palm_target()
    act[2:5] = np.clip(arm_err / ARM_STEP, -1.0, 1.0)
    closure = EXPERT_GRASP if near or e.contacts()[0] else EXPERT_PRESHAPE
    act[6:12] = np.clip((closure - e._syn_c) / HAND_STEP, -1.0, 1.0)
    return act.astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Factory and registration
# ---------------------------------------------------------------------------------------------
def make_mobile_catch(**options: Any) -> gym.Env:
    """Factory behind ``mobile-catch``; validates every option (ValueError naming it)."""
    o = _validate(options)
    env: gym.Env = MobileCatchEnv(**{k: v for k, v in o.items() if k != "noise"})
    if o["noise"] > 0:
        keys = ("rgb", "tactile") if o["render_camera"] else ("tactile",)
        env = ObservationNoise(env, o["noise"], keys=keys)
    return env


register_task(
    "mobile-catch",
    "vitas.envs.mobile_catch:make_mobile_catch",
    DEFAULTS,
    "Catch It!'s Mobile Catch: base + xArm7 + Inspire hand catch a thrown object (5 shapes), "
    "held 15 steps; 17 3x3x3 hand pads in a 32x32x3 map, 63 steps",
    "mujoco",
)
