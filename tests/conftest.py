"""Shared pytest configuration."""

import os

# Keep BLAS single-threaded so parallel test processes don't fight over the two cores.
os.environ.setdefault("OMP_NUM_THREADS", "1")
