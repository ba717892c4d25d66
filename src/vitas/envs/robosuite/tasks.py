"""The task table of the robosuite family: one ``RobosuiteTask`` per task (robosuite env, robots,
horizon, camera pose, pad layout) and the camera / drawing constants shared by the family."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from vitas.envs.tactile import SENSOR_MODELS

FRONT_CAMERA = "vitas_front"
TACTILE_MODELS = SENSOR_MODELS  # vitas.envs.tactile
# Geom groups drawn by our camera: robosuite puts visual geoms in group 1, collision geoms in
# group 0 and the controller's target markers in group 2; vitas.envs.tactile's pad boxes are in
# group 1 (visible: they are the finger's surface) and its taxel reference geoms in group 5.
# Drawing only group 1 hides every internal.
_VISIBLE_GEOM_GROUPS = (1,)
PRIMITIVE_SLICES, PRIMITIVE_STACKS = 16, 4  # camera tessellation of primitives (MuJoCo: 28, 16)


@dataclass(frozen=True)
class CameraPose:
    """A world camera looking from ``pos`` at ``target`` (metres), vertical field of view in deg."""

    pos: tuple[float, float, float]
    target: tuple[float, float, float]
    fovy: float = 45.0


@dataclass(frozen=True)
class RobosuiteTask:
    """Static description of one task of this family."""

    name: str
    env_name: str  # robosuite environment class name (or a vitas subclass key, see _env_class)
    robots: tuple[str, ...]
    horizon: int  # default max_episode_steps (control steps at 20 Hz)
    camera: CameraPose
    pads: str  # "panda" (two finger pads per arm) | "wiping" (two pads under the wiping tool)
    keep_gripper_closed: bool = False  # door: the gripper dim is removed from the action
    square_markers: bool = False  # wipe: draw the dirt markers as squares (see _square_markers)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    # scripted expert ("module:Factory", vitas.envs.registry) and its episode budget in steps
    expert: str | None = None
    expert_max_steps: int | None = None


_TASK_LIST: tuple[RobosuiteTask, ...] = (
    RobosuiteTask(
        "lift",
        "Lift",
        ("Panda",),
        200,
        CameraPose((0.45, 0.0, 1.22), (-0.05, 0.0, 0.94)),
        "panda",
        description="robosuite Lift, 4-4.4 cm cube; success: cube centre > table top + 4 cm",
    ),
    RobosuiteTask(
        "lift-cap",
        "VitasLiftCapsule",
        ("Panda",),
        200,
        CameraPose((0.45, 0.0, 1.22), (-0.05, 0.0, 0.94)),
        "panda",
        description="robosuite Lift with a capsule (r 2 cm, half-length 2 cm) lying along x",
    ),
    RobosuiteTask(
        "lift-can",
        "VitasLiftCylinder",
        ("Panda",),
        200,
        CameraPose((0.45, 0.0, 1.22), (-0.05, 0.0, 0.94)),
        "panda",
        description="robosuite Lift with an upright cylinder (r 2 cm, half-height 2.5 cm)",
    ),
    RobosuiteTask(
        "door",
        "Door",
        ("Panda",),
        300,
        CameraPose((0.45, 0.30, 1.35), (-0.15, -0.15, 1.00)),
        "panda",
        keep_gripper_closed=True,
        env_kwargs={"use_latch": True},
        description="robosuite Door, latch on, gripper kept closed; success: hinge > 0.3 rad",
    ),
    RobosuiteTask(
        "dual-arm-lift",
        "TwoArmLift",
        ("Panda", "Panda"),
        300,
        CameraPose((0.80, 0.0, 1.40), (0.0, 0.0, 0.92), 50.0),
        "panda",
        env_kwargs={"env_configuration": "opposed"},
        description="robosuite TwoArmLift, two opposed Pandas, pads on all four fingers",
    ),
    RobosuiteTask(
        "stack",
        "Stack",
        ("Panda",),
        300,
        CameraPose((0.48, 0.0, 1.24), (-0.03, 0.0, 0.92)),
        "panda",
        description="robosuite Stack: put cube A (red) on cube B (green)",
        expert="vitas.envs.robosuite.experts:StackExpert",
        expert_max_steps=160,
    ),
    RobosuiteTask(
        "wipe",
        "Wipe",
        ("Panda",),
        500,
        CameraPose((0.70, 0.0, 1.45), (0.0, 0.0, 0.85), 50.0),
        "wiping",
        square_markers=True,
        description="robosuite Wipe with its wiping tool; two pads under the wiping surface",
        expert="vitas.envs.robosuite.experts:WipeExpert",
        expert_max_steps=300,
    ),
    RobosuiteTask(
        "assembly",
        "NutAssemblySquare",
        ("Panda",),
        400,
        CameraPose((0.62, -0.12, 1.32), (0.04, 0.08, 0.90), 50.0),
        "panda",
        description="robosuite NutAssemblySquare: put the square nut on its peg",
        expert="vitas.envs.robosuite.experts:AssemblyExpert",
        expert_max_steps=320,
    ),
)
TASKS: dict[str, RobosuiteTask] = {t.name: t for t in _TASK_LIST}
