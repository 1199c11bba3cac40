"""Cable descriptions: the paper's presets and user cable files.

A cable is named by a preset (``usb_nylon``, ...) or by the path of a YAML file with the fields
of :class:`CableSpec`; :func:`load_cable` accepts either, wherever a cable name goes.

Example cable file::

    name: my_cable
    length_m: 1.0
    diameter_m: 0.004
    linear_density_kg_per_m: 0.03
    bending_stiffness_nm2: 3.0e-4
    friction: 0.6
    plug:                      # optional
      diameter_m: 0.0035
      length_m: 0.015
      housing_diameter_m: 0.006
      housing_length_m: 0.02
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from cabletree.config import get_number, get_string, load_mapping
from cabletree.errors import ConfigError, Location, UnknownNameError, did_you_mean

__all__ = ["PRESETS", "CableSpec", "PlugSpec", "load_cable"]


@dataclass(frozen=True)
class PlugSpec:
    """A connector at the cable's tail end: a housing, then a pin (e.g. a 3.5 mm TRS plug).

    Args:
        diameter_m: pin diameter.
        length_m: pin length.
        housing_diameter_m: diameter of the thicker housing between cable and pin.
        housing_length_m: housing length.
    """

    diameter_m: float = 0.0035
    length_m: float = 0.015
    housing_diameter_m: float = 0.006
    housing_length_m: float = 0.02


@dataclass(frozen=True)
class CableSpec:
    """Physical description of a cable (docs/reference/cables.md).

    Args:
        name: preset or file name.
        length_m: total length.
        diameter_m: outer diameter.
        linear_density_kg_per_m: mass per length.
        bending_stiffness_nm2: bending stiffness EI, N*m^2.
        friction: Coulomb friction coefficient against the gel.
        plug: the connector at the tail end, if any.
    """

    name: str
    length_m: float
    diameter_m: float
    linear_density_kg_per_m: float
    bending_stiffness_nm2: float
    friction: float
    plug: PlugSpec | None = None

    @property
    def mass_kg(self) -> float:
        """Mass of the cable without its plug."""
        return self.length_m * self.linear_density_kg_per_m

    @property
    def radius_m(self) -> float:
        """Half the diameter."""
        return self.diameter_m / 2.0

    def housing_opening_m(self, plug: PlugSpec | None = None) -> float:
        """Finger opening halfway between the cable's and a plug housing's diameter: wider
        means the fingers hold the housing.

        Args:
            plug: the plug (default: this cable's; a default :class:`PlugSpec` if it has none).
        """
        plug = plug or self.plug or PlugSpec()
        return self.diameter_m + 0.5 * (plug.housing_diameter_m - self.diameter_m)


PRESETS: dict[str, CableSpec] = {
    "usb_nylon": CableSpec("usb_nylon", 1.0, 0.0035, 0.025, 2e-4, 0.6),
    "hdmi_rubber": CableSpec("hdmi_rubber", 1.0, 0.007, 0.060, 2e-3, 0.9),
    "nylon_rope_thick": CableSpec("nylon_rope_thick", 1.0, 0.006, 0.025, 1e-4, 0.5),
    "nylon_rope_thin": CableSpec("nylon_rope_thin", 1.0, 0.003, 0.006, 1e-5, 0.45),
    "usb_rubber": CableSpec("usb_rubber", 1.0, 0.0035, 0.020, 5e-4, 0.8),
    "headphone": CableSpec("headphone", 1.0, 0.0022, 0.010, 5e-5, 0.7, PlugSpec()),
}
"""The paper's cables; the numbers are estimates, not measurements of the paper's cables."""

PAPER_CABLES = ("usb_nylon", "hdmi_rubber", "nylon_rope_thick", "nylon_rope_thin", "usb_rubber")
"""The five cables of the paper's following experiments."""


def _looks_like_path(name: str) -> bool:
    return name.endswith((".yaml", ".yml")) or "/" in name or Path(name).exists()


def load_cable(name_or_path: str) -> CableSpec:
    """A cable by preset name or from a YAML cable file.

    Args:
        name_or_path: a key of :data:`PRESETS`, or the path of a cable file.

    Returns:
        The cable.

    Raises:
        UnknownNameError: not a preset and not a file.
        ConfigError: the file is invalid (file, line and field named).
    """
    if name_or_path in PRESETS:
        return PRESETS[name_or_path]
    if not _looks_like_path(name_or_path):
        raise UnknownNameError(
            f"unknown cable '{name_or_path}'{did_you_mean(name_or_path, PRESETS)}; "
            f"presets: {', '.join(PRESETS)}, or give the path of a cable YAML file"
        )
    return _cable_from_file(name_or_path)


_CABLE_KEYS = {"name", "length_m", "diameter_m", "linear_density_kg_per_m",
               "bending_stiffness_nm2", "friction", "plug"}
_PLUG_KEYS = {"diameter_m", "length_m", "housing_diameter_m", "housing_length_m"}


def _cable_from_file(path: str) -> CableSpec:
    data, marks = load_mapping(path, "cable file")
    for key in data:
        if key not in _CABLE_KEYS:
            raise ConfigError(f"unknown field{did_you_mean(str(key), _CABLE_KEYS)}",
                              marks.get(str(key), Location(path)), str(key))
    num = {"source": path, "marks": marks}
    spec = CableSpec(
        name=get_string(data, "name", default=Path(path).stem, **num),
        length_m=get_number(data, "length_m", positive=True, maximum=20.0, **num),
        diameter_m=get_number(data, "diameter_m", positive=True, maximum=0.05, **num),
        linear_density_kg_per_m=get_number(data, "linear_density_kg_per_m", positive=True,
                                           maximum=5.0, **num),
        bending_stiffness_nm2=get_number(data, "bending_stiffness_nm2", minimum=0.0,
                                         maximum=10.0, **num),
        friction=get_number(data, "friction", positive=True, maximum=3.0, **num),
    )
    plug = data.get("plug")
    if plug is None:
        return spec
    if not isinstance(plug, dict):
        raise ConfigError("expected a mapping with the plug's dimensions",
                          marks.get("plug", Location(path)), "plug")
    for key in plug:
        if key not in _PLUG_KEYS:
            raise ConfigError(f"unknown field{did_you_mean(str(key), _PLUG_KEYS)}",
                              marks.get(f"plug.{key}", Location(path)), f"plug.{key}")
    pnum = {"source": path, "marks": marks, "prefix": "plug", "positive": True, "maximum": 0.2}
    plug_spec = PlugSpec(
        diameter_m=get_number(plug, "diameter_m", **pnum),
        length_m=get_number(plug, "length_m", **pnum),
        housing_diameter_m=get_number(plug, "housing_diameter_m", **pnum),
        housing_length_m=get_number(plug, "housing_length_m", **pnum),
    )
    return replace(spec, plug=plug_spec)
