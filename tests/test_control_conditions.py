"""The cable-about-to-fall condition."""

import math

from cabletree.control.conditions import FallCheck, FallLimits
from cabletree.types import CableEstimate

LIM = FallLimits(max_abs_y_m=0.005, max_abs_theta_rad=0.5, lost_frames=3, confirm_frames=2)


def est(y=0.0, theta=0.0, quality=1.0, valid=True):
    return CableEstimate(y=y, theta=theta, quality=quality, valid=valid)


def test_centred_cable_is_safe():
    check = FallCheck(LIM)
    assert not any(check.update(est(0.001, 0.1)) for _ in range(20))
    assert check.reason == ""


def test_offset_or_angle_at_the_limit_for_two_frames_triggers():
    check = FallCheck(LIM)
    assert not check.update(est(y=0.0049))
    assert not check.update(est(y=-0.0051))  # one frame: could be an outlier
    assert check.update(est(y=-0.0052))
    assert "|y|" in check.reason
    check.reset()
    assert not check.update(est(theta=-math.radians(35)))
    assert check.update(est(theta=math.radians(31)))
    assert "theta" in check.reason


def test_a_single_outlier_is_forgiven():
    check = FallCheck(LIM)
    assert not check.update(est(y=0.09))
    assert not check.update(est(y=0.001))
    assert not check.update(est(y=0.09))


def test_lost_imprint_triggers_only_after_consecutive_frames():
    check = FallCheck(LIM)
    assert not check.update(est(quality=0.0))
    assert not check.update(est(valid=False))
    assert not check.update(est())  # a good frame resets the count
    assert not check.update(est(valid=False))
    assert not check.update(est(quality=0.0))
    assert check.update(est(valid=False))
    assert "lost" in check.reason
    check.reset()
    assert check.bad_frames == 0


def test_invalid_estimate_values_are_ignored():
    # An invalid estimate's y is meaningless: it must not trigger the |y| test by itself.
    check = FallCheck(LIM)
    assert not check.update(est(y=0.01, valid=False))
