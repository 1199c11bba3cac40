"""Opening a backend by kind: ``"sim"`` (PyBullet) or ``"real"`` (hardware).

The implementations are imported only when asked for, so a machine without a GUI, a robot or
one of the optional pieces can still load trees and run the other kind.
"""

from __future__ import annotations

import importlib
from typing import Any

from cabletree.backends.base import Backend
from cabletree.errors import BackendError, UnknownNameError, did_you_mean

__all__ = ["BACKENDS", "open_backend"]

BACKENDS: tuple[str, ...] = ("sim", "real")
"""The kinds :func:`open_backend` knows."""


def _attribute(module: str, name: str, kind: str) -> Any:
    try:
        found = importlib.import_module(module)
    except ImportError as exc:
        raise BackendError(f"the {kind} backend is not available: cannot import {module} "
                           f"({exc})") from None
    value = getattr(found, name, None)
    if value is None:
        raise BackendError(f"the {kind} backend is not available yet: {module} has no "
                           f"'{name}'")
    return value


def open_backend(kind: str, cable: Any = None, seed: int = 0, gui: bool = False,
                 hardware: str | None = None,
                 sim_options: dict[str, Any] | None = None) -> Backend:
    """Create a backend, ready to use (call ``close()`` or use it as a context manager).

    Args:
        kind: ``"sim"`` or ``"real"``.
        cable: the cable (:class:`~cabletree.cables.CableSpec`) the sim builds; ignored by the
            real backend, which handles whatever cable is in the grippers.
        seed: the episode's seed (sim: every random choice follows from it).
        gui: open the PyBullet GUI (sim only).
        hardware: the hardware configuration file (real only; required there).
        sim_options: further keyword options of ``SimBackend`` (faults, jack clearance, ...).

    Returns:
        The backend, reset with ``seed``.

    Raises:
        UnknownNameError: unknown kind.
        BackendError: the backend cannot be created (not installed, no hardware file, ...).
    """
    if kind == "sim":
        sim_backend = _attribute("cabletree.backends.pybullet", "SimBackend", "sim")
        return sim_backend(cable=cable, seed=seed, gui=gui, **(sim_options or {}))
    if kind == "real":
        if not hardware:
            raise BackendError("the real backend needs a hardware file (--hardware FILE)")
        open_real = _attribute("cabletree.backends.real", "open_real_backend", "real")
        return open_real(hardware)
    raise UnknownNameError(f"unknown backend '{kind}'{did_you_mean(kind, BACKENDS)} "
                           f"(known: {', '.join(BACKENDS)})")
