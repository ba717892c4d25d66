"""Real-robot data path: recordings, import into demos.zarr, LeRobot interop, tactile reader."""
