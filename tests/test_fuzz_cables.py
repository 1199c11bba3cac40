"""Fuzzing the cable file loader: no exception escapes but the library's own errors."""

from __future__ import annotations

import math

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cabletree.cables import CableSpec, load_cable
from cabletree.errors import CabletreeError

FIELDS = ["name", "length_m", "diameter_m", "linear_density_kg_per_m", "bending_stiffness_nm2",
          "friction", "plug"]
PLUG_FIELDS = ["diameter_m", "length_m", "housing_diameter_m", "housing_length_m"]

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
)
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=6)
plug = st.dictionaries(st.sampled_from([*PLUG_FIELDS, "pin"]), values, max_size=5)
documents = st.dictionaries(st.sampled_from([*FIELDS, "colour", "length"]),
                            st.one_of(values, plug), max_size=8)

SUPPRESS = [HealthCheck.function_scoped_fixture, HealthCheck.too_slow]


def _check(path):
    try:
        spec = load_cable(str(path))
    except CabletreeError:
        return
    assert isinstance(spec, CableSpec)
    for name in ("length_m", "diameter_m", "linear_density_kg_per_m", "friction"):
        value = getattr(spec, name)
        assert math.isfinite(value) and value > 0


@settings(max_examples=300, deadline=None, suppress_health_check=SUPPRESS)
@given(documents)
def test_structured_cable_files(tmp_path, doc):
    path = tmp_path / "cable.yaml"
    path.write_text(yaml.safe_dump(doc, allow_unicode=True))
    _check(path)


@settings(max_examples=250, deadline=None, suppress_health_check=SUPPRESS)
@given(st.binary(max_size=300), st.integers(0, 200))
def test_raw_bytes_spliced_into_a_good_file(tmp_path, junk, at):
    good = (b"length_m: 1.0\ndiameter_m: 0.004\nlinear_density_kg_per_m: 0.03\n"
            b"bending_stiffness_nm2: 3.0e-4\nfriction: 0.6\n")
    path = tmp_path / "cable.yaml"
    path.write_bytes(good[:at] + junk + good[at:])
    _check(path)
