"""Test-wide set-up: import vitas first so the offscreen GL backend is chosen before mujoco loads."""

import vitas  # noqa: F401
