"""cabletree: tactile cable following and plug insertion with a tactile-reactive gripper.

The package mirrors the system of She et al., *Cable Manipulation with a Tactile-Reactive
Gripper* (RSS 2020): perception turns GelSight frames into cable estimates, controllers turn
estimates into commands, skills hold controllers, py_trees behaviours wrap skills, and a backend
(PyBullet simulation or real hardware) executes the commands. docs/architecture.md has the layers
and README.md the way in.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("cabletree")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
