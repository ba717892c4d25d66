"""Run ``vitas eval-il`` with a per-episode error in cube A's position in the Stack state observation.

Diagnostic for issue 15 (how precisely must a policy know where cube A is?): the image
policies' features locate cube A to ~1-2 cm (docs/results.md, probe table) and they close the
gripper ~3 cm from it. This shifts cube A's position by a fixed horizontal offset of R metres in
a random direction, drawn per episode from its reset seed, everywhere the state observation
holds it (proprio columns: cubeA_pos 9-11 += d, cubeA_to_cubeB 23-25 -= d, gripper_to_cubeA
26-28 += d; see noquat.py for the layout), like a perception error that is constant over an
episode. The simulator and the scripted expert are untouched. It imports ``noquat`` first, so
the cube quaternions are zeroed as well: it evaluates the policy trained by noquat.py.

    python offset.py R eval-il RUN --episodes 50 --ddim-eta 1.0 --env-options render_camera=False
"""

import sys

import noquat  # noqa: F401  (zeroes the cube quaternions: the policy was trained without them)
import numpy as np

from vitas.envs.robosuite.env import RobosuiteTactileEnv

RADIUS = float(sys.argv[1])
_proprio, _reset = RobosuiteTactileEnv._proprio, RobosuiteTactileEnv.reset


def _reset_offset(self, *, seed=None, options=None):  # type: ignore[no-untyped-def]
    theta = np.random.default_rng([7, 0 if seed is None else seed]).uniform(0.0, 2 * np.pi)
    self._cube_a_offset = RADIUS * np.array([np.cos(theta), np.sin(theta), 0.0], np.float32)
    return _reset(self, seed=seed, options=options)


def _proprio_offset(self, rs_obs):  # type: ignore[no-untyped-def]
    p = _proprio(self, rs_obs)
    assert p.shape == (32,), p.shape
    d = getattr(self, "_cube_a_offset", np.zeros(3, np.float32))
    p = p.copy()
    p[9:12] += d
    p[23:26] -= d
    p[26:29] += d
    return p


RobosuiteTactileEnv.reset = _reset_offset  # type: ignore[method-assign]
RobosuiteTactileEnv._proprio = _proprio_offset  # type: ignore[method-assign]

if __name__ == "__main__":
    from vitas.cli import main

    sys.exit(main(sys.argv[2:]))
