"""Reading a tactile sensor through perception: the robot's only sense of the cable.

A :class:`TactileReader` turns the frames of one sensor into :class:`CableEstimate` values
with a calibrated :class:`~cabletree.perception.pipeline.TactilePipeline`, once per new frame,
and keeps the latest estimate so that every skill and condition of a tick sees the same one.
It also holds the plug detector, which the follow skill feeds while sliding (a squeeze during
a regrasp changes the imprint and must not count as the plug).

Calibration is what a user records on a real sensor: a no-contact reference frame and frames of
a ball of known radius pressed into the gel. A sensor offers it either ready-made
(``sensor.calibration``, e.g. loaded from the hardware configuration's calibration file) or as
recordings to calibrate from (``sensor.calibration_set(n, seed=...)`` returning
``(image, BallPress)`` pairs, which the simulated sensor renders).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from cabletree.errors import BackendError
from cabletree.perception.calibration import Calibration, calibrate
from cabletree.perception.pipeline import TactilePipeline
from cabletree.perception.plug import PlugDetector
from cabletree.skills.context import register_skill
from cabletree.types import CableEstimate, TactileFrame

if TYPE_CHECKING:
    from cabletree.backends.base import TactileSensor
    from cabletree.skills.context import RobotContext

__all__ = ["CALIBRATION_PRESSES", "TactileReader", "calibration_for"]

CALIBRATION_PRESSES = 30
"""Ball presses used when a sensor has to be calibrated from recordings."""


def calibration_for(sensor: TactileSensor, presses: int = CALIBRATION_PRESSES,
                    seed: int = 0) -> Calibration:
    """The perception calibration of a sensor (see the module docstring).

    Args:
        sensor: the tactile sensor.
        presses: ball presses to record when calibrating from recordings.
        seed: which presses.

    Returns:
        The calibration.

    Raises:
        BackendError: the sensor offers neither a calibration nor recordings.
    """
    ready = getattr(sensor, "calibration", None)
    if callable(ready):
        ready = ready()
    if isinstance(ready, Calibration):
        return ready
    record = getattr(sensor, "calibration_set", None)
    if record is None:  # the simulated sensor records its presses through its renderer
        record = getattr(getattr(sensor, "renderer", None), "calibration_set", None)
    if callable(record):
        return calibrate(record(presses, seed=seed), sensor.reference().image,
                         geometry=sensor.geometry)
    raise BackendError(f"tactile sensor '{sensor.name}' has no calibration: give its "
                       "calibration file in the hardware configuration")


class TactileReader:
    """Perception on one sensor, shared by the skills of a run.

    Args:
        sensor: the tactile sensor.
        calibration: its calibration (default: :func:`calibration_for`).
        pipeline: the perception to use instead (anything with ``estimate(frame)`` and
            ``reset()``; ``calibration`` is then not used).
    """

    def __init__(self, sensor: TactileSensor, calibration: Calibration | None = None,
                 pipeline: Any = None):
        self.sensor = sensor
        self.pipeline = pipeline if pipeline is not None else \
            TactilePipeline(calibration or calibration_for(sensor))
        self.plug = PlugDetector()
        self.latest = CableEstimate()
        self.latest_seq: int | None = None
        self.latest_frame: TactileFrame | None = None
        self.invalid_run = 0
        self.frames = 0

    def reset(self) -> None:
        """Forget the marker tracks, the plug baseline and the latest estimate (a new grasp)."""
        self.pipeline.reset()
        self.plug.reset()
        self.latest = CableEstimate()
        self.latest_seq = None
        self.invalid_run = 0

    def poll(self) -> CableEstimate | None:
        """Read the sensor; estimate if the frame is new.

        Returns:
            The new estimate, or None when no new frame has arrived since the last poll.
        """
        frame = self.sensor.read()
        if frame.seq < 0 or frame.seq == self.latest_seq:
            return None
        self.latest_seq = frame.seq
        self.latest_frame = frame
        est = self.pipeline.estimate(frame)
        self.latest = est
        self.frames += 1
        self.invalid_run = 0 if est.valid else self.invalid_run + 1
        return est


def _reader(which: str) -> Any:
    def factory(context: RobotContext) -> TactileReader:
        backend = context.require_backend()
        sensors = backend.sensors
        if which not in sensors:
            raise BackendError(f"the {backend.name} backend has no '{which}' tactile "
                               f"sensor (has: {', '.join(sensors) or 'none'})")
        return TactileReader(sensors[which])

    return factory


register_skill("tactile.moving", _reader("moving"))
register_skill("tactile.fixed", _reader("fixed"))
