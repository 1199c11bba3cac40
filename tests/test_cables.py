"""Cable presets and user cable files."""

from __future__ import annotations

import pytest

from cabletree.cables import PAPER_CABLES, PRESETS, load_cable
from cabletree.errors import ConfigError, UnknownNameError

GOOD = """\
name: thick_test
length_m: 0.8
diameter_m: 0.004
linear_density_kg_per_m: 0.03
bending_stiffness_nm2: 3.0e-4
friction: 0.6
plug:
  diameter_m: 0.0035
  length_m: 0.015
  housing_diameter_m: 0.006
  housing_length_m: 0.02
"""


def test_presets_are_the_papers_cables_and_the_headphone_has_a_plug():
    assert set(PAPER_CABLES) <= set(PRESETS)
    assert PRESETS["headphone"].plug is not None
    assert PRESETS["headphone"].plug.diameter_m == pytest.approx(0.0035)
    assert all(PRESETS[c].plug is None for c in PAPER_CABLES)


def test_load_by_name_and_from_file(tmp_path):
    assert load_cable("usb_nylon") is PRESETS["usb_nylon"]
    f = tmp_path / "c.yaml"
    f.write_text(GOOD)
    c = load_cable(str(f))
    assert c.name == "thick_test" and c.length_m == 0.8 and c.plug.housing_length_m == 0.02
    assert c.mass_kg == pytest.approx(0.024)


def test_unknown_name_suggests_the_closest_preset():
    with pytest.raises(UnknownNameError, match="did you mean 'usb_nylon'"):
        load_cable("usb_nylom")


@pytest.mark.parametrize(
    ("old", "new", "field", "line"),
    [
        ("diameter_m: 0.004", "diameter_m: -0.004", "diameter_m", 3),
        ("friction: 0.6", "friction: lots", "friction", 6),
        ("length_m: 0.8\n", "", "length_m", 0),
        ("  housing_length_m: 0.02", "  housing_length_m: 0", "plug.housing_length_m", 11),
        ("friction: 0.6", "friction: .nan", "friction", 6),
        ("friction: 0.6", "friktion: 0.6", "friktion", 6),
    ],
)
def test_bad_cable_files_name_the_file_field_and_line(tmp_path, old, new, field, line):
    f = tmp_path / "bad.yaml"
    f.write_text(GOOD.replace(old, new))
    with pytest.raises(ConfigError) as info:
        load_cable(str(f))
    msg = str(info.value)
    assert str(f) in msg and f"'{field}'" in msg
    if line:
        assert f"{f}:{line}:" in msg


def test_duplicate_keys_and_non_mapping_files_are_rejected(tmp_path):
    f = tmp_path / "dup.yaml"
    f.write_text(GOOD + "friction: 0.7\n")
    with pytest.raises(ConfigError, match="duplicate key 'friction'"):
        load_cable(str(f))
    f.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_cable(str(f))
    with pytest.raises(ConfigError, match="not found"):
        load_cable(str(tmp_path / "missing.yaml"))
