"""Plugins: behaviours, backends and device kinds from other packages, without editing cabletree.

A package adds to cabletree through Python packaging's entry points, in these groups:

=============================  ==============================================================
``cabletree.behaviours``       a module; importing it registers behaviours
                               (:func:`cabletree.behaviours.registry.register`)
``cabletree.backends``         a backend factory, ``factory(options) -> Backend``
                               (:class:`BackendOptions`), named by the entry point's name
``cabletree.arms``             a device kind for the real backend's ``arm: {kind: NAME}``
``cabletree.grippers``         the same for ``grippers.moving|fixed: {kind: NAME}``
``cabletree.tactile_sensors``  the same for ``sensors.moving|fixed: {kind: NAME}``
=============================  ==============================================================

For example, in a plugin's ``pyproject.toml``::

    [project.entry-points."cabletree.backends"]
    kinematic = "my_lab.backend:open_kinematic"

Code that is not installed as a package is loaded with ``--plugin MODULE_OR_FILE`` on the
command line (:func:`load_plugin`): a module importable by name, or a ``.py`` file. Such code
registers its kinds itself with :func:`register_kind`. Tree files never import code.

Every kind records where it came from (``cabletree``, an entry point's distribution, or a
``--plugin`` argument); the same name registered twice in one group is a
:class:`PluginError` naming both origins.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import Any

from cabletree.errors import CabletreeError, UnknownNameError, did_you_mean

__all__ = [
    "BUILTIN",
    "GROUPS",
    "BackendOptions",
    "Kind",
    "PluginError",
    "current_origin",
    "kind",
    "kinds",
    "load_entry_points",
    "load_plugin",
    "loaded_plugins",
    "register_kind",
]

GROUPS: dict[str, str] = {
    "behaviours": "cabletree.behaviours",
    "backends": "cabletree.backends",
    "arms": "cabletree.arms",
    "grippers": "cabletree.grippers",
    "tactile_sensors": "cabletree.tactile_sensors",
}
"""Short group name -> entry-point group."""

BUILTIN = "cabletree"
"""The origin of the kinds cabletree itself provides."""


class PluginError(CabletreeError, ValueError):
    """A plugin cannot be loaded, or two plugins register one name."""


@dataclass(frozen=True)
class BackendOptions:
    """What ``cabletree run`` (and the other commands) hand a backend factory.

    Args:
        cable: the run's cable (:class:`~cabletree.cables.CableSpec`; a simulator builds it).
        seed: the episode's seed.
        gui: open a viewer, if the backend has one.
        hardware: the hardware configuration file, if one was given.
        sim_options: further options of a simulated backend (faults, jack clearance, ...).
        dry_run: the real backend reads the arm and sends it no motion (grippers and sensors
            live); :func:`~cabletree.backends.factory.open_backend` refuses it for any other
            backend.
        speed_fraction: the real backend sets the robot's speed slider to this (0 < F <= 1);
            refused for any other backend, as ``dry_run``.
    """

    cable: Any = None
    seed: int = 0
    gui: bool = False
    hardware: str | None = None
    sim_options: dict[str, Any] = field(default_factory=dict)
    dry_run: bool = False
    speed_fraction: float | None = None


@dataclass(frozen=True)
class Kind:
    """One registered kind: a backend factory or a device kind.

    Args:
        group: the short group name (a key of :data:`GROUPS`).
        name: the name a command line or hardware file uses.
        target: the factory, or a ``"module:attribute"`` string imported on first use.
        origin: where it came from (:data:`BUILTIN`, ``"entry point NAME = VALUE
            (distribution D)"`` or ``"--plugin ARG"``).
    """

    group: str
    name: str
    target: Callable[..., Any] | str
    origin: str

    def load(self) -> Callable[..., Any]:
        """The factory (importing it if it was given as ``"module:attribute"``).

        Raises:
            PluginError: it cannot be imported.
        """
        if callable(self.target):
            return self.target
        module, _, attr = self.target.partition(":")
        try:
            found: Any = importlib.import_module(module)
            for part in attr.split(".") if attr else []:
                found = getattr(found, part)
        except (ImportError, AttributeError) as exc:
            raise PluginError(f"{self.group[:-1]} kind '{self.name}' ({self.origin}): cannot "
                              f"load {self.target}: {exc}") from None
        if not callable(found):
            raise PluginError(f"{self.group[:-1]} kind '{self.name}' ({self.origin}): "
                              f"{self.target} is not callable")
        return found


_KINDS: dict[str, dict[str, Kind]] = {g: {} for g in GROUPS}
_PLUGINS: list[dict[str, str]] = []
_loaded_entry_points = False
_current_origin: list[str] = []


def _check_group(group: str) -> None:
    if group not in GROUPS:
        raise ValueError(f"unknown plugin group '{group}' (known: {', '.join(GROUPS)})")


def register_kind(group: str, name: str, target: Callable[..., Any] | str,
                  origin: str | None = None) -> Kind:
    """Register a backend factory or a device kind under ``name``.

    Args:
        group: ``"backends"``, ``"arms"``, ``"grippers"`` or ``"tactile_sensors"``.
        name: the name users give.
        target: the factory, or ``"module:attribute"``.
        origin: where it comes from (default: the ``--plugin`` or entry point being loaded,
            else the calling code's module).

    Returns:
        The registered kind.

    Raises:
        PluginError: ``name`` is already registered in ``group`` by another origin.
    """
    _check_group(group)
    if group == "behaviours":
        raise ValueError("behaviours are registered with cabletree.behaviours.registry.register")
    _builtins()
    if not name or not isinstance(name, str):
        raise PluginError(f"{group}: a kind needs a non-empty name, got {name!r}")
    if origin is None:
        origin = _current_origin[-1] if _current_origin else _caller_module()
    existing = _KINDS[group].get(name)
    if existing is not None:
        if existing.origin == origin and existing.target == target:
            return existing  # the same module imported twice
        raise PluginError(f"{group[:-1]} kind '{name}' is registered twice: by {existing.origin} "
                          f"and by {origin}")
    entry = Kind(group, name, target, origin)
    _KINDS[group][name] = entry
    return entry


def _caller_module() -> str:
    frame = sys._getframe(2)
    return f"module {frame.f_globals.get('__name__', '?')}"


def kinds(group: str) -> dict[str, Kind]:
    """Every kind of ``group`` by name (entry points loaded first)."""
    _check_group(group)
    load_entry_points()
    return dict(_KINDS[group])


def kind(group: str, name: str, what: str = "") -> Kind:
    """The kind called ``name`` in ``group``.

    Args:
        group: the short group name.
        name: the kind's name.
        what: how the error names the thing asked for (default: the group's singular).

    Raises:
        UnknownNameError: no such kind (with a "did you mean" and the known names).
    """
    known = kinds(group)
    if name not in known:
        label = what or group[:-1].replace("_", " ")
        names = sorted(known)
        raise UnknownNameError(f"unknown {label} '{name}'{did_you_mean(name, names)} "
                               f"(known: {', '.join(names) or 'none'})")
    return known[name]


def _origin_of(ep: EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    pkg = f" (distribution {dist.name} {dist.version})" if dist is not None else ""
    return f"entry point {ep.name} = {ep.value}{pkg}"


def load_entry_points() -> None:
    """Load every installed plugin's entry points, once.

    Behaviour modules are imported (their import registers the behaviours); backend and
    device kinds are registered by name and imported on first use.

    Raises:
        PluginError: a behaviour module cannot be imported, or two plugins register one name.
    """
    global _loaded_entry_points
    if _loaded_entry_points:
        return
    _loaded_entry_points = True
    _builtins()
    for group, ep_group in GROUPS.items():
        for ep in sorted(entry_points(group=ep_group), key=lambda e: (e.name, e.value)):
            origin = _origin_of(ep)
            if group == "behaviours":
                _import_behaviours(ep.value, origin)
            else:
                register_kind(group, ep.name, ep.value, origin)
            _PLUGINS.append({"group": ep_group, "name": ep.name, "value": ep.value,
                             "origin": origin})


def _import_behaviours(module: str, origin: str) -> None:
    _current_origin.append(origin)
    try:
        importlib.import_module(module.partition(":")[0])
    except ImportError as exc:
        raise PluginError(f"behaviour plugin {origin}: cannot import {module}: {exc}") from None
    finally:
        _current_origin.pop()


def load_plugin(spec: str) -> None:
    """Load a plugin that is not installed: a module name or a ``.py`` file.

    Its import registers what it provides (behaviours with ``register``, kinds with
    :func:`register_kind`); their origin is ``--plugin SPEC``.

    Args:
        spec: ``my_lab.behaviours`` or ``path/to/plugin.py``.

    Raises:
        PluginError: the module or file cannot be found or imported.
    """
    load_entry_points()
    origin = f"--plugin {spec}"
    if any(p["origin"] == origin for p in _PLUGINS):
        return
    _current_origin.append(origin)
    try:
        if spec.endswith(".py") or "/" in spec or Path(spec).is_file():
            path = Path(spec)
            if not path.is_file():
                raise PluginError(f"--plugin {spec}: no such file")
            name = f"cabletree_plugin_{path.stem}"
            loader_spec = importlib.util.spec_from_file_location(name, path)
            if loader_spec is None or loader_spec.loader is None:
                raise PluginError(f"--plugin {spec}: not a Python file")
            module = importlib.util.module_from_spec(loader_spec)
            sys.modules[name] = module
            try:
                loader_spec.loader.exec_module(module)
            except CabletreeError:
                raise
            except Exception as exc:
                sys.modules.pop(name, None)
                raise PluginError(f"--plugin {spec}: importing it failed: "
                                  f"{type(exc).__name__}: {exc}") from None
        else:
            try:
                importlib.import_module(spec)
            except CabletreeError:
                raise
            except ImportError as exc:
                raise PluginError(f"--plugin {spec}: cannot import it: {exc}") from None
    finally:
        _current_origin.pop()
    _PLUGINS.append({"group": "--plugin", "name": spec, "value": spec, "origin": origin})


def loaded_plugins() -> list[dict[str, str]]:
    """The entry points and ``--plugin`` modules loaded, in load order."""
    load_entry_points()
    return [dict(p) for p in _PLUGINS]


def current_origin() -> str | None:
    """The plugin being loaded now (for registries that record origins), or None."""
    return _current_origin[-1] if _current_origin else None


_builtins_registered = False


def _builtins() -> None:
    global _builtins_registered
    if _builtins_registered:
        return
    _builtins_registered = True
    for name, target in (("sim", "cabletree.backends.factory:open_sim"),
                         ("real", "cabletree.backends.factory:open_real")):
        register_kind("backends", name, target, BUILTIN)
    for group, name, target in (
            ("arms", "ur", "cabletree.backends.real.backend:build_ur_arm"),
            ("grippers", "dynamixel", "cabletree.backends.real.backend:build_dynamixel_gripper"),
            ("tactile_sensors", "gelsight",
             "cabletree.backends.real.backend:build_gelsight_sensor")):
        register_kind(group, name, target, BUILTIN)
