"""Run a vitas CLI command with the cubes' orientations hidden from the Stack state observation.

Diagnostic for issue 15 (is cube A's yaw what the image policies cannot see?): with
``object_state=True`` the Stack proprio is eef_pos (3), eef_quat (4), gripper_qpos (2), then
robosuite's object-state: cubeA_pos (3), cubeA_quat (4), cubeB_pos (3), cubeB_quat (4),
cubeA_to_cubeB (3), gripper_to_cubeA (3), gripper_to_cubeB (3) (checked on the demos:
cubeA_to_cubeB = B - A, gripper_to_cubeA = A - eef_pos). This zeroes the two cube
quaternions (proprio columns 12-15 and 19-22) wherever the environment builds proprio, so the
demonstrations collected and the evaluation episodes both lack them; the scripted expert reads
the simulator state and is unaffected.

    python noquat.py collect --task stack --episodes 50 --out demos/stack_noquat.zarr \
        --env-options object_state=True --no-extra-cameras
    python noquat.py train-il ...; python noquat.py eval-il ...
"""

import sys

from vitas.envs.robosuite.env import RobosuiteTactileEnv

QUAT_COLUMNS = list(range(12, 16)) + list(range(19, 23))
_orig = RobosuiteTactileEnv._proprio


def _proprio_noquat(self, rs_obs):  # type: ignore[no-untyped-def]
    p = _orig(self, rs_obs)
    if self.options.object_state:
        assert p.shape == (32,), p.shape
        p = p.copy()
        p[QUAT_COLUMNS] = 0.0
    return p


RobosuiteTactileEnv._proprio = _proprio_noquat  # type: ignore[method-assign]

if __name__ == "__main__":
    from vitas.cli import main

    sys.exit(main(sys.argv[1:]))
