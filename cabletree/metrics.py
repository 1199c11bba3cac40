"""Metrics from the simulator's ground truth: what a run really did, not what the robot felt.

The simulator knows how much cable passed through the moving gripper and where the plug ended
relative to the jack; a real robot does not. These numbers judge a run (``run --json``'s
``followed_fraction`` and ``inserted``, the benchmarks' tables) and are read only here, in
the simulator, in :mod:`cabletree.bench` and in :mod:`cabletree.testing`: the runner, the
skills and the behaviours never see them. A backend hands them to a run through its
:meth:`~cabletree.backends.base.Backend.probes`: the simulator's :class:`TruthProbe` adds the
truth to each run-log record and to the run's summary.
"""

from __future__ import annotations

from typing import Any

__all__ = ["TruthProbe", "truth_metrics", "truth_record"]


def _read(truth: Any, *names: str) -> Any:
    """The first of ``names`` the truth object has, called if it is a method."""
    for name in names:
        value = getattr(truth, name, None)
        if value is not None:
            return value() if callable(value) else value
    return None


def _truth_of(source: Any) -> Any:
    """The ground-truth object of a backend, or ``source`` itself if it is one."""
    return getattr(source, "truth", source)


def truth_metrics(source: Any, cable_length_m: float | None) -> dict[str, Any]:
    """Ground-truth metrics of a run: followed fraction and length, plug seated.

    Reads ``followed_fraction()``, ``followed_length_m()`` and ``plug_state().seated`` (None
    for a cable without a plug) from the ground truth.

    Args:
        source: a backend with a ``truth`` (the simulator), its ground truth itself, or None.
        cable_length_m: the cable's length, to turn an arc length into a fraction.

    Returns:
        ``{"followed_fraction", "followed_m", "inserted", "plug"}``, each None when unknown
        (``plug``: the plug state's depth, radial offset, tilt and seated flag).
    """
    out: dict[str, Any] = {"followed_fraction": None, "followed_m": None, "inserted": None,
                           "plug": None}
    truth = None if source is None else _truth_of(source)
    if truth is None:
        return out
    fraction = _read(truth, "followed_fraction")
    length = _read(truth, "followed_length_m", "followed_arc_length_m")
    if fraction is None and length is not None and cable_length_m:
        fraction = float(length) / cable_length_m
    if length is None and fraction is not None and cable_length_m:
        length = float(fraction) * cable_length_m
    out["followed_fraction"] = None if fraction is None else float(fraction)
    out["followed_m"] = None if length is None else float(length)
    plug = _read(truth, "plug_state")
    seated = getattr(plug, "seated", None) if plug is not None else None
    out["inserted"] = None if seated is None else bool(seated)
    if seated is not None:
        out["plug"] = {"depth_m": float(plug.depth_m),
                       "radial_offset_m": float(plug.radial_offset_m),
                       "tilt_rad": float(plug.tilt_rad), "seated": bool(seated)}
    return out


def truth_record(source: Any) -> dict[str, Any]:
    """The ground truth of this instant, for a run-log record (replay and metrics).

    Args:
        source: a backend with a ``truth``, or its ground truth itself.

    Returns:
        ``{"y", "theta", "alpha", "followed_m", "held"}`` and, with a plug, ``"plug"``:
        ``{"depth_m", "radial_offset_m", "tilt_rad"}``.
    """
    truth = _truth_of(source)
    st = truth.cable_state()
    record: dict[str, Any] = {"y": st.y, "theta": st.theta, "alpha": st.alpha,
                              "followed_m": truth.followed_length_m(), "held": truth.held()}
    plug = _read(truth, "plug_state")
    if plug is not None:
        record["plug"] = {"depth_m": plug.depth_m, "radial_offset_m": plug.radial_offset_m,
                          "tilt_rad": plug.tilt_rad}
    return record


class TruthProbe:
    """The simulator's ground truth, offered to a run (a :class:`~cabletree.backends.base.
    RunProbe`): a ``"truth"`` entry in each full run-log record, and the summary's
    ``followed_fraction``, ``inserted`` and ``plug``.

    Args:
        truth: the simulator's ground truth (``SimBackend.truth``).
    """

    def __init__(self, truth: Any):
        self.truth = truth

    def tick_record(self) -> dict[str, Any]:
        """Fields to add to a full run-log record."""
        return {"truth": truth_record(self.truth)}

    def result_fields(self, cable_length_m: float | None) -> dict[str, Any]:
        """The run's truth metrics (:func:`truth_metrics`)."""
        return truth_metrics(self.truth, cable_length_m)
