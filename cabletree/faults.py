"""Fault injection for the simulator: what a real set-up does wrong, on purpose and seeded.

A :class:`SimFaults` is given to :class:`~cabletree.backends.pybullet.SimBackend` (``faults=``),
to ``cabletree run`` (``--faults FILE`` and the single-fault flags) and to ``cabletree bench``
(``--faults FILE`` applies it to every trial of a suite; ``bench faults`` runs a grid of them).
A faults file is a flat YAML mapping of the fields below, every one optional::

    # faults.yaml: a slow, noisy set-up
    tactile_drop: 0.1          # share of tactile frames lost
    tactile_latency_s: 0.05    # capture-to-availability delay
    tactile_noise_sigma: 5     # image noise (grey levels) added to the sensor's own
    gripper_lag_s: 0.03        # delay before a gripper command reaches the servo
    arm_noise_m_s: 0.002       # std of a random TCP velocity error (0.1 s correlation)
    arm_speed_scale: 0.9       # share of the commanded TCP velocity the arm realises

Every random fault draws from the episode's seed, so a run under faults is reproducible.
Faults act behind the safety envelope: commands are checked against the limits before the
simulated hardware delays or distorts them, as a real arm's tracking error happens after its
controller accepted the command.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cabletree.config import get_number, load_mapping
from cabletree.errors import ConfigError, Location, did_you_mean

__all__ = ["FAULT_BOUNDS", "SimFaults", "load_faults"]

FAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "tactile_drop": (0.0, 0.95),
    "tactile_latency_s": (0.0, 5.0),
    "tactile_noise_sigma": (0.0, 100.0),
    "gripper_lag_s": (0.0, 5.0),
    "arm_noise_m_s": (0.0, 0.1),
    "arm_speed_scale": (0.1, 2.0),
}
"""Accepted range of each field (inclusive)."""


@dataclass(frozen=True)
class SimFaults:
    """The faults of one simulated set-up (all off by default).

    Args:
        tactile_drop: probability that a tactile frame is lost (both sensors).
        tactile_latency_s: delay from a tactile capture to its availability.
        tactile_noise_sigma: image noise added in quadrature to the sensor's own, grey levels.
        gripper_lag_s: delay before a width/current command reaches either gripper's servo.
        arm_noise_m_s: std. dev. of a random error on the TCP's linear velocity (each axis,
            an Ornstein-Uhlenbeck process with :data:`ARM_NOISE_TAU_S` correlation time).
        arm_speed_scale: the share of the commanded TCP twist the arm realises.
    """

    tactile_drop: float = 0.0
    tactile_latency_s: float = 0.0
    tactile_noise_sigma: float = 0.0
    gripper_lag_s: float = 0.0
    arm_noise_m_s: float = 0.0
    arm_speed_scale: float = 1.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            lo, hi = FAULT_BOUNDS[f.name]
            if isinstance(value, bool) or not isinstance(value, int | float) \
                    or not lo <= float(value) <= hi:
                raise ConfigError(f"must be a number in [{lo:g}, {hi:g}], got {value!r}",
                                  field=f.name)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> SimFaults:
        """Faults from a plain mapping (a bench condition's ``faults``).

        Raises:
            ConfigError: an unknown field or a value out of range (the field named).
        """
        for key in data:
            if key not in FAULT_BOUNDS:
                raise ConfigError(f"unknown fault{did_you_mean(str(key), FAULT_BOUNDS)}",
                                  field=str(key))
        return cls(**{k: v for k, v in data.items() if v is not None})

    @property
    def any(self) -> bool:
        """Whether any fault is on."""
        return self != SimFaults()

    def tactile_options(self) -> dict[str, float]:
        """The ``SimTactileSensor`` keyword options these faults set."""
        pairs = (("drop_probability", self.tactile_drop), ("latency_s", self.tactile_latency_s),
                 ("extra_noise_sigma", self.tactile_noise_sigma))
        return {k: float(v) for k, v in pairs if v}

    def to_json(self) -> dict[str, float]:
        """The fields that differ from the fault-free default."""
        default = SimFaults()
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)
                if getattr(self, f.name) != getattr(default, f.name)}

    def merged(self, **changes: float | None) -> SimFaults:
        """A copy with the given fields replaced (``None`` values are ignored)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})


def load_faults(path: str | Path) -> SimFaults:
    """Read a faults file (module notes).

    Args:
        path: the YAML file.

    Returns:
        The faults.

    Raises:
        ConfigError: unreadable, not a mapping, an unknown field, or a value that is not a
            number in range; the file, line and field are named.
    """
    src = str(path)
    data, marks = load_mapping(path, "faults file")
    for key in data:
        if key not in FAULT_BOUNDS:
            raise ConfigError(f"unknown fault{did_you_mean(str(key), FAULT_BOUNDS)}",
                              marks.get(str(key), Location(src)), str(key))
    return SimFaults(**{key: get_number(data, key, source=src, marks=marks,
                                        default=getattr(SimFaults, key), minimum=lo, maximum=hi)
                        for key, (lo, hi) in FAULT_BOUNDS.items()})
