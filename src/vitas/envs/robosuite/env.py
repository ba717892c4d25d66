"""``RobosuiteTactileEnv``: a robosuite task with tactile pads and a fast camera as a gymnasium
env (dict observation; the layout is in the ``vitas.envs.robosuite`` docstring), and the
family's factory ``make_robosuite_task``."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from vitas._gl import create_renderer, release_renderer
from vitas.envs.robosuite.options import RobosuiteOptions
from vitas.envs.robosuite.pads import _PAD_CONTACT_TEMPLATE, task_pads
from vitas.envs.robosuite.patches import _env_class, _import_robosuite
from vitas.envs.robosuite.tasks import (
    _VISIBLE_GEOM_GROUPS,
    FRONT_CAMERA,
    PRIMITIVE_SLICES,
    PRIMITIVE_STACKS,
    TASKS,
    RobosuiteTask,
)
from vitas.envs.tactile import TactileReader
from vitas.envs.wrappers import ObservationNoise


class RobosuiteTactileEnv(gym.Env):
    """A robosuite task with tactile pads and a fast camera, as a gymnasium env (dict obs).

    Attributes: ``tactile_channels`` (C per pad), ``rs`` (the robosuite env), ``task``,
    ``options``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, task: RobosuiteTask, options: RobosuiteOptions) -> None:
        import mujoco

        super().__init__()
        self.task, self.options = task, options
        self.render_mode = "rgb_array"
        _import_robosuite()
        from robosuite.controllers import load_composite_controller_config

        cls = _env_class(task.env_name)
        robots: str | list[str] = list(task.robots) if len(task.robots) > 1 else task.robots[0]
        self._pads = task_pads(task, options.tactile_model)
        rs = cls.__new__(cls)
        # read by _initialize_sim_with_pads during robosuite's constructor
        rs._vitas_pads = tuple(self._pads)
        rs._vitas_cameras = ((FRONT_CAMERA, task.camera),)
        rs._vitas_light_robot = options.light_robot
        rs._vitas_square_markers = task.square_markers
        rs._vitas_pad_contact_like = tuple(
            (f"{pad.name}_pad", _PAD_CONTACT_TEMPLATE[task.pads].format(i=i // 2, k=i % 2 + 1))
            for i, pad in enumerate(self._pads)
        )
        rs._vitas_excludes = tuple(
            (f"gripper{i}_right_finger_joint1_tip", f"gripper{i}_right_finger_joint2_tip")
            for i in range(len(task.robots))
            if task.pads == "panda"
        )
        if task.pads == "panda":  # (left, right) pad geom names per gripper naming prefix
            rs._vitas_grasp_geoms = {
                f"gripper{i}_right_": (
                    [f"{self._pads[2 * i].name}_pad"],
                    [f"{self._pads[2 * i + 1].name}_pad"],
                )
                for i in range(len(task.robots))
            }
        rs.__init__(
            robots=robots,
            controller_configs=load_composite_controller_config(controller="BASIC", robot="Panda"),
            has_renderer=False,
            has_offscreen_renderer=False,
            use_camera_obs=False,
            hard_reset=False,
            reward_shaping=options.reward_shaping,
            horizon=options.max_episode_steps,
            ignore_done=True,  # truncation is ours (max_episode_steps)
            seed=options.seed,
            **task.env_kwargs,
        )
        self.rs = rs
        self._model = rs.sim.model._model
        self._data = rs.sim.data._data
        # sensors are evaluated once per control step, not in each physics substep
        # (see _post_action_with_sensors; TactileReader evaluates them on demand too)
        self._model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        self._reader = TactileReader(self._model, self._pads)
        self.tactile_channels = int(self._reader.channels)
        self.tactile_scale = self._reader.reference_value  # a firm grasp (noise unit)

        cams = [
            mujoco.mj_id2name(self._model, mujoco.mjtObj.mjOBJ_CAMERA, i)
            for i in range(self._model.ncam)
        ]
        if options.camera not in cams:
            rs.close()
            raise ValueError(
                f"option camera={options.camera!r} is invalid for task {task.name!r}; "
                f"allowed: {', '.join(cams)}"
            )
        self._camera_id = cams.index(options.camera)
        self._renderer: Any = None
        self._scene_option: Any = None
        self._frame = np.zeros((options.image_size, options.image_size, 3), np.uint8)
        self._t = 0

        n_arm = len(task.robots) * 6
        self._n_action = n_arm if task.keep_gripper_closed else int(rs.action_spec[0].shape[0])
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self._n_action,), np.float32)
        proprio = self._proprio(rs._get_observations(force_update=True))
        tactile = self._reader.read(self._data)
        s = options.image_size
        self.observation_space = gym.spaces.Dict(
            {
                "rgb": gym.spaces.Box(0, 255, (s, s, 3), np.uint8),
                "tactile": gym.spaces.Box(-np.inf, np.inf, tactile.shape, np.float32),
                "proprio": gym.spaces.Box(-np.inf, np.inf, proprio.shape, np.float32),
            }
        )

    # ---- gymnasium API -----------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            # robosuite's placement samplers and robot init noise hold this very Generator
            self.rs.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        rs_obs = self.rs.reset()
        if self.rs.sim.model._model is not self._model:  # never with hard_reset=False
            raise RuntimeError("robosuite rebuilt its model on reset; tactile reader is stale")
        self._t = 0
        return self._obs(rs_obs), {"is_success": bool(self.rs._check_success())}

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self._n_action,):
            raise ValueError(f"action shape {a.shape} != ({self._n_action},)")
        a = np.clip(np.nan_to_num(a), -1.0, 1.0)
        if self.task.keep_gripper_closed:
            a = np.concatenate([a, np.ones(len(self.task.robots))])  # +1 = close
        rs_obs, reward, done, rs_info = self.rs.step(a)
        self._t += 1
        success = bool(self.rs._check_success())
        terminated = bool(done) or (self.options.terminate_on_success and success)
        truncated = (not terminated) and self._t >= self.options.max_episode_steps
        info = {"is_success": success}
        info.update({k: v for k, v in rs_info.items() if k != "add_vals"})
        return self._obs(rs_obs), float(reward), terminated, truncated, info

    def render(self) -> np.ndarray:
        """The last rgb frame [H, W, 3] uint8 (the camera of option ``camera``)."""
        return self._frame.copy()

    def close(self) -> None:
        release_renderer(getattr(self, "_renderer", None))
        self._renderer = None
        if getattr(self, "rs", None) is not None:
            self.rs.close()
            self.rs = None  # type: ignore[assignment]

    # ---- observation -------------------------------------------------------------------------

    def _proprio(self, rs_obs: dict[str, np.ndarray]) -> np.ndarray:
        parts = []
        for i in range(len(self.task.robots)):
            parts += [
                rs_obs[f"robot{i}_eef_pos"],
                rs_obs[f"robot{i}_eef_quat"],
                rs_obs[f"robot{i}_gripper_qpos"],
            ]
        if self.options.object_state:
            parts.append(rs_obs["object-state"])
        return np.concatenate(parts).astype(np.float32)

    def _obs(self, rs_obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.options.render_camera:
            self._frame = self._render()
        return {
            "rgb": self._frame.copy(),
            "tactile": self._reader.read(self._data).astype(np.float32, copy=False),
            "proprio": self._proprio(rs_obs),
        }

    def _render(self) -> np.ndarray:
        """One frame with settings tuned for a software renderer: no anti-aliasing, coarser
        primitives, no shadows, reflections or skybox, only visual geoms (group 1), no sites."""
        import mujoco

        if self._renderer is None:
            # read when the GL context is created: no anti-aliasing; primitives (cylinders,
            # capsules, spheres) tessellated 16 x 4 instead of 28 x 16 -- Wipe's 100 cylinder
            # markers alone cost ~30 ms a frame at the default on llvmpipe, ~5 ms at 16 x 4
            self._model.vis.quality.offsamples = 0
            self._model.vis.quality.numslices = PRIMITIVE_SLICES
            self._model.vis.quality.numstacks = PRIMITIVE_STACKS
            s = self.options.image_size
            # tracked: closed by close(), or before interpreter teardown (vitas._gl)
            self._renderer = create_renderer(self._model, s, s)
            flags = self._renderer.scene.flags
            flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
            flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False
            opt = mujoco.MjvOption()
            opt.geomgroup[:] = 0
            for g in _VISIBLE_GEOM_GROUPS:
                opt.geomgroup[g] = 1
            opt.sitegroup[:] = 0
            self._scene_option = opt
        self._renderer.update_scene(
            self._data, camera=self._camera_id, scene_option=self._scene_option
        )
        return self._renderer.render()

    # ---- simulator state for scripted experts ------------------------------------------------

    def _body_pose(self, body: str) -> tuple[np.ndarray, np.ndarray]:
        bid = self.rs.sim.model.body_name2id(body)
        wxyz = self._data.xquat[bid]
        return self._data.xpos[bid].copy(), np.array([wxyz[1], wxyz[2], wxyz[3], wxyz[0]])

    def eef_pos(self, arm: int = 0) -> np.ndarray:
        """World position (3,) of robot ``arm``'s grip site (between the fingertips), metres."""
        return self._data.site_xpos[self.rs.robots[arm].eef_site_id["right"]].copy()

    def base_rotation(self, arm: int = 0) -> np.ndarray:
        """World rotation matrix (3, 3) of robot ``arm``'s controller base frame (the site
        ``robot{arm}_right_center``, the frame OSC deltas are expressed in)."""
        sid = self.rs.sim.model.site_name2id(
            f"{self.rs.robots[arm].robot_model.naming_prefix}right_center"
        )
        return self._data.site_xmat[sid].reshape(3, 3).copy()

    def eef_quat(self, arm: int = 0) -> np.ndarray:
        """World orientation (4,) xyzw of robot ``arm``'s grip site."""
        import mujoco

        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, self._data.site_xmat[self.rs.robots[arm].eef_site_id["right"]])
        return np.array([q[1], q[2], q[3], q[0]])

    def gripper_qpos(self, arm: int = 0) -> np.ndarray:
        """Finger joint positions (2,) of robot ``arm`` (m; ~0.04 each open, ~0 closed)."""
        idx = self.rs.robots[arm]._ref_gripper_joint_pos_indexes["right"]
        return np.array([self._data.qpos[i] for i in (idx or [])])

    def is_grasping(self, obj: str, arm: int = 0) -> bool:
        """robosuite's grasp check: both finger pads of ``arm`` touch object ``obj``
        (a key of ``sim_state()["objects"]``)."""
        return bool(
            self.rs._check_grasp(
                gripper=self.rs.robots[arm].gripper["right"], object_geoms=self._grasp_target(obj)
            )
        )

    def _grasp_target(self, obj: str) -> Any:
        rs, name = self.rs, self.task.env_name
        targets: dict[str, Any] = {}
        if name in ("Lift", "VitasLiftCapsule", "VitasLiftCylinder"):
            targets["cube"] = rs.cube
        elif name == "Stack":
            targets = {"cubeA": rs.cubeA, "cubeB": rs.cubeB}
        elif name == "NutAssemblySquare":
            targets["nut"] = rs.nuts[rs.nut_id]
        elif name == "TwoArmLift":
            targets = {"handle0": rs.pot.handle0_geoms, "handle1": rs.pot.handle1_geoms}
        elif name == "Door":
            targets["handle"] = rs.door.important_geoms["handle"]
        if obj not in targets:
            raise ValueError(
                f"object {obj!r} is invalid for task {self.task.name!r}; "
                f"allowed: {', '.join(targets) or '(none)'}"
            )
        return targets[obj]

    def sim_state(self) -> dict[str, Any]:
        """Simulator state for scripted experts (world frame, metres, quaternions xyzw).

        Returns a dict:
          "eef_pos"      [A, 3]  grip-site positions of the A arms
          "eef_quat"     [A, 4]  grip-site orientations
          "gripper_qpos" [A, G]  finger joint positions (G = 2; 0 for the wiping tool)
          "table_height" float   table top z
          "objects"      {name: {"pos": [3], "quat": [4]}} task objects:
              lift*: cube | stack: cubeA, cubeB | assembly: nut, nut_handle (pos only), peg |
              door: door, handle (pos only) | dual-arm-lift: pot, handle0, handle1 (pos only)
          task extras: door "hinge_angle", "handle_angle" (rad); wipe "markers_left" (int),
              "marker_centroid" [3] (mean position of the markers not wiped yet)
        """
        rs, name = self.rs, self.task.env_name
        arms = range(len(self.task.robots))
        state: dict[str, Any] = {
            "eef_pos": np.stack([self.eef_pos(i) for i in arms]),
            "eef_quat": np.stack([self.eef_quat(i) for i in arms]),
            "gripper_qpos": np.stack([self.gripper_qpos(i) for i in arms]),
            "table_height": float(rs.model.mujoco_arena.table_offset[2]),
        }
        objects: dict[str, dict[str, np.ndarray]] = {}

        def body(key: str, body_name: str) -> None:
            pos, quat = self._body_pose(body_name)
            objects[key] = {"pos": pos, "quat": quat}

        def site(key: str, site_name: str) -> None:
            objects[key] = {
                "pos": self._data.site_xpos[rs.sim.model.site_name2id(site_name)].copy()
            }

        if name in ("Lift", "VitasLiftCapsule", "VitasLiftCylinder"):
            body("cube", rs.cube.root_body)
        elif name == "Stack":
            body("cubeA", rs.cubeA.root_body)
            body("cubeB", rs.cubeB.root_body)
        elif name == "NutAssemblySquare":
            nut = rs.nuts[rs.nut_id]
            body("nut", nut.root_body)
            site("nut_handle", nut.important_sites["handle"])
            body("peg", "peg1")
        elif name == "Door":
            body("door", rs.door.root_body)
            site("handle", rs.door.important_sites["handle"])
            state["hinge_angle"] = float(self._data.qpos[rs.hinge_qpos_addr])
            state["handle_angle"] = float(self._data.qpos[rs.handle_qpos_addr])
        elif name == "TwoArmLift":
            body("pot", rs.pot.root_body)
            site("handle0", rs.pot.important_sites["handle0"])
            site("handle1", rs.pot.important_sites["handle1"])
        elif name == "Wipe":
            markers = [m for m in rs.model.mujoco_arena.markers if m not in rs.wiped_markers]
            state["markers_left"] = len(markers)
            pos = [self._body_pose(m.root_body)[0] for m in markers]
            state["marker_centroid"] = np.mean(pos, axis=0) if pos else np.full(3, np.nan)
        state["objects"] = objects
        return state


def make_robosuite_task(task: str, **options: Any) -> gym.Env:
    """Create task ``task`` of this family (options as in ``RobosuiteOptions``)."""
    if task not in TASKS:
        raise ValueError(f"unknown robosuite task {task!r}; allowed: {', '.join(TASKS)}")
    opts = RobosuiteOptions(**options)
    env: gym.Env = RobosuiteTactileEnv(TASKS[task], opts)
    if opts.noise > 0:
        inner = env
        env = ObservationNoise(env, level=opts.noise, seed=opts.seed)
        if not hasattr(env, "tactile_channels"):
            env.tactile_channels = inner.tactile_channels  # type: ignore[attr-defined]
    return env
