"""Grip controller: PD on D plus the leaky-integrator target."""

import itertools

import pytest

from cabletree.control.grip import GripConfig, GripController

CFG = GripConfig(kp_per_s=2.0, kd_per_s=1.0, leak=0.9, d_base_m=1e-4, d_boost_m=2e-4,
                 max_speed_m_s=0.01)


def test_at_target_with_good_imprint_holds_still():
    ctl = GripController(CFG)
    for _ in range(50):
        u = ctl.update(CFG.d_base_m, 1.0)
    assert u == pytest.approx(0.0, abs=1e-12)
    assert ctl.target_m == pytest.approx(CFG.d_base_m)


def test_friction_step_above_target_opens_with_derivative_kick_then_proportional():
    ctl = GripController(CFG)
    ctl.update(CFG.d_base_m, 1.0)
    step = 5e-5
    u_kick = ctl.update(CFG.d_base_m + step, 1.0)
    u_after = ctl.update(CFG.d_base_m + step, 1.0)
    assert u_kick == pytest.approx(CFG.kp_per_s * step + CFG.kd_per_s * step)
    assert u_after == pytest.approx(CFG.kp_per_s * step)
    assert u_after > 0  # too much friction: open, i.e. reduce the grip force
    assert ctl.update(CFG.d_base_m - step, 1.0) < 0  # too little: close


def test_no_derivative_kick_on_first_cycle_after_reset():
    ctl = GripController(CFG)
    ctl.update(0.0, 1.0)
    ctl.reset()
    assert ctl.update(CFG.d_base_m + 1e-4, 1.0) == pytest.approx(CFG.kp_per_s * 1e-4)


def test_target_rises_while_imprint_is_poor_and_decays_back():
    ctl = GripController(CFG)
    targets = []
    for _ in range(30):
        ctl.update(CFG.d_base_m, 0.0)
        targets.append(ctl.target_m)
    assert all(b > a for a, b in itertools.pairwise(targets))
    # Geometric approach to base + boost: L[n] = 1 - a^n.
    assert targets[-1] == pytest.approx(CFG.d_base_m + CFG.d_boost_m * (1 - CFG.leak ** 30))
    # With D at the old base the error is negative: close, press harder for a better imprint.
    assert ctl.last_command_m_s < 0
    peak = ctl.target_m
    decay = []
    for _ in range(60):
        ctl.update(CFG.d_base_m, 1.0)
        decay.append(ctl.target_m)
    assert all(b < a for a, b in itertools.pairwise(decay))
    excess = decay[-1] - CFG.d_base_m
    assert excess == pytest.approx((peak - CFG.d_base_m) * CFG.leak ** 60, rel=1e-9)
    assert decay[-1] > CFG.d_base_m  # it never undershoots the baseline


def test_command_is_clamped_and_quality_outside_range_is_clipped():
    ctl = GripController(CFG)
    assert ctl.update(1.0, 1.0) == pytest.approx(CFG.max_speed_m_s)
    assert ctl.update(-1.0, 1.0) == pytest.approx(-CFG.max_speed_m_s)
    ctl.reset()
    ctl.update(CFG.d_base_m, 5.0)  # clipped to 1: stays at the baseline
    assert ctl.target_m == pytest.approx(CFG.d_base_m)


@pytest.mark.parametrize("field, value", [("leak", 1.0), ("leak", -0.1), ("kp_per_s", -1.0),
                                          ("max_speed_m_s", 0.0), ("rate_hz", float("nan"))])
def test_bad_config_is_refused(field, value):
    with pytest.raises(ValueError, match=field):
        GripConfig(**{field: value})
