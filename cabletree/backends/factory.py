"""Opening a backend by kind: ``"sim"`` (PyBullet), ``"real"`` (hardware), or a plugin's.

A plugin's backend is a factory registered in the ``cabletree.backends`` entry-point group
(or with :func:`cabletree.plugins.register_kind` by a ``--plugin`` module), called with a
:class:`~cabletree.plugins.BackendOptions` and returning a :class:`Backend`.

The implementations are imported only when asked for, so a machine without a GUI, a robot or
one of the optional pieces can still load trees and run the other kind.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from cabletree.backends.base import Backend
from cabletree.errors import BackendError, UnknownNameError

if TYPE_CHECKING:
    from cabletree.plugins import BackendOptions

__all__ = ["BACKENDS", "backend_names", "open_backend", "open_real", "open_sim"]

BACKENDS: tuple[str, ...] = ("sim", "real")
"""cabletree's own backend kinds; plugins add more (:func:`backend_names`)."""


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


def open_sim(options: BackendOptions) -> Backend:
    """The ``sim`` backend: PyBullet (``cabletree.backends.pybullet.SimBackend``)."""
    sim_backend = _attribute("cabletree.backends.pybullet", "SimBackend", "sim")
    return sim_backend(cable=options.cable, seed=options.seed, gui=options.gui,
                       **options.sim_options)


def open_real(options: BackendOptions) -> Backend:
    """The ``real`` backend: the hardware the file ``options.hardware`` describes."""
    if not options.hardware:
        raise BackendError("the real backend needs a hardware file (--hardware FILE)")
    open_real_backend = _attribute("cabletree.backends.real", "open_real_backend", "real")
    if not (options.dry_run or options.speed_fraction is not None):
        return open_real_backend(options.hardware)
    return open_real_backend(options.hardware, dry_run=options.dry_run,
                             speed_fraction=options.speed_fraction)


def backend_names() -> list[str]:
    """Every backend kind: cabletree's (:data:`BACKENDS`), then the plugins', sorted."""
    from cabletree.plugins import kinds

    extra = sorted(set(kinds("backends")) - set(BACKENDS))
    return [*BACKENDS, *extra]


def open_backend(kind: str, cable: Any = None, seed: int = 0, gui: bool = False,
                 hardware: str | None = None,
                 sim_options: dict[str, Any] | None = None, dry_run: bool = False,
                 speed_fraction: float | None = None) -> Backend:
    """Create a backend, ready to use (call ``close()`` or use it as a context manager).

    Args:
        kind: ``"sim"``, ``"real"`` or a plugin's backend (:mod:`cabletree.plugins`).
        cable: the cable (:class:`~cabletree.cables.CableSpec`) the sim builds; ignored by the
            real backend, which handles whatever cable is in the grippers.
        seed: the episode's seed (sim: every random choice follows from it).
        gui: open the PyBullet GUI (sim only).
        hardware: the hardware configuration file (real only; required there).
        sim_options: further keyword options of ``SimBackend`` (faults, jack clearance, ...).
        dry_run: real only: read the arm, send it no motion (grippers and sensors live).
        speed_fraction: real only: the robot's speed slider for the run (0 < F <= 1).

    Returns:
        The backend, reset with ``seed``.

    Raises:
        UnknownNameError: unknown kind (the message lists the known ones).
        BackendError: the backend cannot be created (not installed, no hardware file, a
            plugin's factory returned something else than a Backend, ...).
    """
    from cabletree.plugins import BackendOptions
    from cabletree.plugins import kind as find_kind

    if not isinstance(kind, str) or not kind:
        raise UnknownNameError(f"unknown backend {kind!r} (known: {', '.join(backend_names())})")
    entry = find_kind("backends", kind, "backend")
    if (dry_run or speed_fraction is not None) and kind != "real":
        # a backend that did not know them would move its arm at full speed
        raise BackendError(f"--dry-run and --speed-fraction are for the real backend, not "
                           f"'{kind}'")
    options = BackendOptions(cable=cable, seed=seed, gui=gui, hardware=hardware,
                             sim_options=dict(sim_options or {}), dry_run=dry_run,
                             speed_fraction=speed_fraction)
    backend = entry.load()(options)
    if not isinstance(backend, Backend):
        raise BackendError(f"backend '{kind}' ({entry.origin}) returned "
                           f"{type(backend).__name__}, not a cabletree Backend")
    return backend
