"""The insertion's search pattern: nearest places first, evenly spaced, covering its disc."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cabletree.skills.plug import InsertSkill, search_pattern


def test_pattern_rings_hold_six_k_places_at_k_steps():
    places = np.array(search_pattern(4e-4, 3))
    assert len(places) == 6 + 12 + 18
    radii = np.hypot(places[:, 0], places[:, 1])
    np.testing.assert_allclose(radii[:6], 4e-4)
    np.testing.assert_allclose(radii[6:18], 8e-4)
    np.testing.assert_allclose(radii[18:], 12e-4)
    assert np.all(np.diff(radii) >= -1e-12), "nearest places first"


@pytest.mark.parametrize("rings", [1, 3, 5])
def test_every_point_of_the_disc_is_near_a_place(rings):
    # the chamfer catches the pin within ~0.5 mm: no point of the searched disc may lie
    # further than one step from the aligned place or a place of the pattern
    step = InsertSkill.SEARCH_STEP_M
    places = np.vstack([[0.0, 0.0], np.array(search_pattern(step, rings))])
    r = np.sqrt(np.random.default_rng(0).uniform(0, 1, 2000)) * rings * step
    a = np.random.default_rng(1).uniform(0, 2 * math.pi, 2000)
    pts = np.column_stack([r * np.cos(a), r * np.sin(a)])
    nearest = np.min(np.linalg.norm(pts[:, None, :] - places[None, :, :], axis=2), axis=1)
    assert nearest.max() <= step, f"{nearest.max() * 1e3:.2f} mm from every place"


def test_no_rings_means_no_search():
    assert search_pattern(4e-4, 0) == []
