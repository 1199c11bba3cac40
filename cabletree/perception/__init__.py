"""Tactile perception: uint8 GelSight frames -> CableEstimate. No backend imports.

Modules, one concept each: :mod:`~cabletree.perception.calibration` (ball-press colour ->
slope table, saved and loaded), :mod:`~cabletree.perception.depth` (free-boundary DCT Poisson
solve), :mod:`~cabletree.perception.contact` (contact region, PCA pose, area, width),
:mod:`~cabletree.perception.markers` (detection, matching, mean displacement D),
:mod:`~cabletree.perception.plug` (plug detection over a stream) and
:mod:`~cabletree.perception.pipeline` (the entry point, :class:`TactilePipeline`).

Typical use::

    cal = calibrate(presses, reference_image)        # once per sensor; cal.save("moving.npz")
    pipeline = TactilePipeline(Calibration.load("moving.npz"))
    estimate = pipeline.estimate(sensor.read())      # CableEstimate
"""

from cabletree.perception.calibration import Calibration, calibrate
from cabletree.perception.pipeline import TactilePipeline
from cabletree.perception.plug import PlugDetector

__all__ = ["Calibration", "PlugDetector", "TactilePipeline", "calibrate"]
