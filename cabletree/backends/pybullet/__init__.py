"""The PyBullet simulation backend (docs/concepts/simulator.md).

``SimBackend`` is the entry point; ``SimBackend.truth`` is the ground truth for tests,
metrics and benchmarks only.
"""

from cabletree.backends.pybullet.backend import SIM_LIMITS, SimBackend

__all__ = ["SIM_LIMITS", "SimBackend"]
