"""Shared pytest configuration."""

import os

# Keep BLAS single-threaded so parallel test processes don't fight over the two cores.
os.environ.setdefault("OMP_NUM_THREADS", "1")

pytest_plugins = ["cabletree.testing"]  # fixtures: sim/kinematic backends, tree loader
