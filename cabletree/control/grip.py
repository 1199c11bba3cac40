"""Cable grip controller: PD on the friction signal D plus a leaky integrator on quality.

The paper (She et al. 2020, eq. 1-2) regulates the mean marker displacement D (approximately
proportional to the friction force) to a target D_t with a PD law whose output is the
finger-opening reference velocity, and raises the target through a leaky integrator while
the tactile imprint is poor. Taken literally, ``D_t[n] = a D_t[n-1] + (1-a)(1-S)`` decays to
zero while the imprint is good (S = 1), which would squeeze the cable until it sticks, and its
steady value under S = 0 is 1 (a dimensionless number, not a displacement). The form used
here keeps the paper's integrator as a dimensionless "poor imprint" level ``L`` and adds it to
a baseline target::

    L[n]   = a L[n-1] + (1 - a) (1 - S[n])        0 <= L <= 1
    D_t[n] = D_base + G L[n]                       metres of marker displacement
    e[n]   = D[n] - D_t[n]
    u[n]   = Kp e[n] + Kd (e[n] - e[n-1])          finger-opening velocity, m/s (> 0 opens)

Sign: friction above target (e > 0) opens the fingers, reducing the normal force and with it
the friction; a poor imprint raises D_t, so e < 0 and the fingers close, pressing the cable
deeper into the gel for a larger imprint. The controller is pure (numbers in, a number out):
the caller integrates ``u`` into a finger-width target at the grip rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["GripConfig", "GripController"]


@dataclass(frozen=True)
class GripConfig:
    """Gains and targets of the grip controller (units in the names).

    Args:
        kp_per_s: proportional gain, (m/s of opening) per metre of D error.
        kd_per_s: derivative gain on the per-cycle change of the error, (m/s) per metre.
        leak: integrator leakage a per cycle, in [0, 1); closer to 1 is slower.
        d_base_m: baseline target D while the imprint is good, metres.
        d_boost_m: G, how far the target rises when the imprint stays poor (L -> 1), metres.
        max_speed_m_s: the opening velocity is clamped to +- this.
        rate_hz: the rate :meth:`GripController.update` is called at (the paper: 60 Hz).

    Defaults, tuned in the simulator on usb_nylon: perception's D there is about 0.19 mm per
    newton of friction on the pad, and the sim servo adds about 1 N of squeeze per mm of
    width target, so D moves about 0.11 mm per mm of opening; Kp = 10 /s makes the D loop's
    time constant about 1 s. D_base = 0.12 mm is the friction the sim's initial grasp gives
    (about 0.65 N of sliding friction, five times the hanging weight); the leak 0.95 per
    60 Hz cycle is a 0.33 s time constant.
    """

    kp_per_s: float = 10.0
    kd_per_s: float = 5.0
    leak: float = 0.95
    d_base_m: float = 0.12e-3
    d_boost_m: float = 0.10e-3
    max_speed_m_s: float = 0.005
    rate_hz: float = 60.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.leak < 1.0:
            raise ValueError(f"GripConfig.leak must be in [0, 1), got {self.leak}")
        for name in ("kp_per_s", "kd_per_s", "d_base_m", "d_boost_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"GripConfig.{name} must be finite and >= 0, got {value}")
        for name in ("max_speed_m_s", "rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"GripConfig.{name} must be finite and > 0, got {value}")


class GripController:
    """The PD + leaky-integrator grip law of the module docstring, one call per grip cycle.

    Args:
        config: gains and targets.
    """

    def __init__(self, config: GripConfig | None = None):
        self.config = config or GripConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the history (new grasp): no poor-imprint level, no previous error."""
        self.poor_level = 0.0
        self._previous_error_m: float | None = None
        self.last_command_m_s = 0.0

    @property
    def target_m(self) -> float:
        """The present target D_t, metres."""
        return self.config.d_base_m + self.config.d_boost_m * self.poor_level

    def update(self, friction_d_m: float, quality: float) -> float:
        """One grip cycle.

        Args:
            friction_d_m: measured mean marker displacement D, metres.
            quality: grasp quality S in [0, 1] (1 good). Pass 0 when there is no valid
                estimate: the controller then closes, which is what an empty grip needs.

        Returns:
            The finger-opening reference velocity, m/s (positive opens), clamped.
        """
        cfg = self.config
        s = min(max(float(quality), 0.0), 1.0)
        self.poor_level = cfg.leak * self.poor_level + (1.0 - cfg.leak) * (1.0 - s)
        error = float(friction_d_m) - self.target_m
        # No derivative kick on the first cycle of a grasp.
        previous = error if self._previous_error_m is None else self._previous_error_m
        u = cfg.kp_per_s * error + cfg.kd_per_s * (error - previous)
        self._previous_error_m = error
        self.last_command_m_s = min(max(u, -cfg.max_speed_m_s), cfg.max_speed_m_s)
        return self.last_command_m_s
