"""robosuite 1.5.2 task family with tactile finger pads: lift (cube / capsule / cylinder), door,
dual-arm lift, stack, wipe and nut assembly.

Every task wraps a real robosuite environment (Panda robot(s), composite ``BASIC`` controller
with an ``OSC_POSE`` arm, ``hard_reset=False``, ``reward_shaping=True``) and adds to its MJCF,
before compilation, through ``mujoco.MjSpec``:

* tactile pads (``vitas.envs.tactile.add_pads``) on the inner faces of both Panda fingers
  (pad +z = toward the other finger), or under the wiping tool's surface for ``wipe``;
* one close front camera ``vitas_front`` per task that shows the gripper(s) and the object(s).

The model is compiled once; resets only reset the MuJoCo data (``hard_reset=False``), so the
``TactileReader`` and the renderer stay valid for the life of the environment.

Observation (one step, no frame stacking; see ``vitas.envs``):
  "rgb"      uint8   [H, W, 3]      ``mujoco.Renderer`` frame of option ``camera``, right side up
                                    (all zeros with ``render_camera=False``)
  "tactile"  float32 [P*C, Ht, Wt]  P pads (2; 4 for dual-arm-lift), pad-major, symlog'd
  "proprio"  float32 [D]            per arm: eef pos (3, world, m), eef quat (4, xyzw, world),
                                    gripper finger qpos (2; 0 for the wiping tool), arms in order
                                    robot0, robot1 -> D = 9 (single Panda), 18 (two), 7 (wipe);
                                    with ``object_state=True`` robosuite's object-state follows
                                    (privileged; stack +23, assembly +14, wipe +8)

Action, Box [-1, 1] (robosuite OSC_POSE, ``input_ref_frame="base"``, delta mode: 1.0 = 5 cm of
translation / 0.5 rad of axis-angle rotation per control step at 20 Hz), per arm:
  [dx, dy, dz, dax, day, daz, gripper]      gripper: -1 open, +1 close
  lift / lift-cap / lift-can / stack / assembly: 7;  dual-arm-lift: 14 (robot0 then robot1);
  door: 6 (gripper held closed by the environment);  wipe: 6 (the wiping tool has no gripper dof).

Speed on a software renderer (docs/benchmarks.md): our own ``mujoco.Renderer`` (robosuite's
camera observations are off) without anti-aliasing, shadows or reflections, coarser primitives,
arm links drawn with their collision hulls (option ``light_robot``); sensors evaluated once per
control step instead of in each of robosuite's 25 physics substeps.

``env.unwrapped.sim_state()`` returns the simulator state that scripted experts use (see
``RobosuiteTactileEnv.sim_state``); ``pos_action`` / ``rot_action`` turn world-frame targets into
OSC actions; ``scripted_lift_action(env)`` is the scripted lift expert.
robosuite itself is imported only when an environment is created.

Package layout:
  tasks.py    the task table (``RobosuiteTask``, ``TASKS``) and camera / drawing constants
  options.py  ``RobosuiteOptions`` (validated options) and the registered defaults
  patches.py  lazy robosuite import; env subclasses adding pads + camera, grasp check, sensors
  visuals.py  light robot visuals (collision hulls) and square Wipe markers
  pads.py     ``task_pads``: the PadConfigs of each task
  env.py      ``RobosuiteTactileEnv`` and the factory ``make_robosuite_task``
  control.py  ``pos_action`` / ``rot_action`` (OSC actions from world targets), lift expert
  experts.py  scripted experts of stack, wipe, assembly (declared in the task table)
  __init__.py registers every task with ``vitas.envs.registry``
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym

# MuJoCo picks its OpenGL backend when it is first imported: default to EGL (headless; works on
# the software llvmpipe renderer) unless the user chose one.
os.environ.setdefault("MUJOCO_GL", "egl")

from vitas.envs.registry import register_task
from vitas.envs.robosuite.control import pos_action, rot_action, scripted_lift_action
from vitas.envs.robosuite.env import RobosuiteTactileEnv, make_robosuite_task
from vitas.envs.robosuite.options import RobosuiteOptions, _defaults
from vitas.envs.robosuite.pads import task_pads
from vitas.envs.robosuite.tasks import _TASK_LIST, TASKS, CameraPose, RobosuiteTask


def _factory(name: str) -> Any:
    def factory(**options: Any) -> gym.Env:
        return make_robosuite_task(name, **options)

    factory.__name__ = f"make_{name.replace('-', '_')}"
    factory.__doc__ = f"Factory of task {name!r}: {TASKS[name].description}"
    return factory


for _t in _TASK_LIST:
    _fn = _factory(_t.name)
    globals()[_fn.__name__] = _fn
    register_task(
        _t.name,
        f"{__name__}:{_fn.__name__}",
        _defaults(_t),
        _t.description,
        family="robosuite",
        expert=_t.expert,
        expert_max_steps=_t.expert_max_steps,
    )

__all__ = [
    "TASKS",
    "CameraPose",
    "RobosuiteOptions",
    "RobosuiteTactileEnv",
    "RobosuiteTask",
    "make_robosuite_task",
    "pos_action",
    "rot_action",
    "scripted_lift_action",
    "task_pads",
]
