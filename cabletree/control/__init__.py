"""Controllers: grip PD + leaky integrator, pose controllers, model fitting.

Pure: state in, command out; no backend or py_trees imports.

- :mod:`~cabletree.control.grip`: :class:`GripController` (finger-opening velocity from D, S).
- :mod:`~cabletree.control.pose`: open loop, P and LQR pose controllers, the phi -> TCP
  velocity geometry and alpha from measurements.
- :mod:`~cabletree.control.model`: :class:`CableModel`, least-squares fitting, LQR design.
- :mod:`~cabletree.control.conditions`: the "cable about to fall" check.
"""

from cabletree.control.conditions import FallCheck, FallLimits
from cabletree.control.grip import GripConfig, GripController
from cabletree.control.model import (
    CableModel,
    FitResult,
    design_lqr,
    fit_linear_model,
    load_default_model,
)
from cabletree.control.pose import (
    CONTROLLERS,
    LowPass,
    LQRController,
    OpenLoopController,
    PController,
    PoseController,
    alpha_from_measurements,
    make_pose_controller,
    phi_from_velocity,
    pulling_velocity,
)

__all__ = [
    "CONTROLLERS",
    "CableModel",
    "FallCheck",
    "FallLimits",
    "FitResult",
    "GripConfig",
    "GripController",
    "LQRController",
    "LowPass",
    "OpenLoopController",
    "PController",
    "PoseController",
    "alpha_from_measurements",
    "design_lqr",
    "fit_linear_model",
    "load_default_model",
    "make_pose_controller",
    "phi_from_velocity",
    "pulling_velocity",
]
