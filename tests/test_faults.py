"""Fault injection: the faults file, and each fault's effect on the simulated hardware."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cabletree.backends.pybullet import SimBackend
from cabletree.bench.paper import FAULT_GRID, FAULTS
from cabletree.errors import CabletreeError, ConfigError
from cabletree.faults import FAULT_BOUNDS, SimFaults, load_faults


def test_faults_file_reads_every_field(tmp_path):
    f = tmp_path / "faults.yaml"
    f.write_text("tactile_drop: 0.1\ntactile_latency_s: 0.05\ngripper_lag_s: 0.03\n"
                 "arm_noise_m_s: 0.002\narm_speed_scale: 0.9\n")
    faults = load_faults(f)
    assert faults == SimFaults(tactile_drop=0.1, tactile_latency_s=0.05, gripper_lag_s=0.03,
                               arm_noise_m_s=0.002, arm_speed_scale=0.9)
    assert faults.tactile_options() == {"drop_probability": 0.1, "latency_s": 0.05}
    assert faults.to_json()["arm_speed_scale"] == 0.9 and "tactile_noise_sigma" \
        not in faults.to_json()
    assert not SimFaults().any and faults.any


@pytest.mark.parametrize("text, field, line", [
    ("tactile_drop: 0.1\ngripper_lagg_s: 0.1\n", "gripper_lagg_s", 2),
    ("tactile_drop: 1.5\n", "tactile_drop", 1),
    ("arm_speed_scale: 0\n", "arm_speed_scale", 1),
    ("tactile_latency_s: -0.1\n", "tactile_latency_s", 1),
    ("\narm_noise_m_s: fast\n", "arm_noise_m_s", 2),
])
def test_bad_faults_file_names_file_line_and_field(tmp_path, text, field, line):
    f = tmp_path / "faults.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_faults(f)
    assert info.value.field == field
    assert f"{f}:{line}:" in str(info.value)


def test_faults_from_a_mapping_are_checked():
    assert SimFaults.from_mapping({"gripper_lag_s": 0.02}).gripper_lag_s == 0.02
    with pytest.raises(ConfigError, match="did you mean 'tactile_drop'"):
        SimFaults.from_mapping({"tactile_drops": 0.1})
    with pytest.raises(ConfigError, match="arm_noise_m_s"):
        SimFaults(arm_noise_m_s=1.0)
    assert SimFaults().merged(tactile_drop=None, gripper_lag_s=0.1) == SimFaults(gripper_lag_s=0.1)


def test_run_with_a_bad_faults_file_or_flag_exits_2(tmp_path):
    f = tmp_path / "faults.yaml"
    f.write_text("gripper_lag_s: 9\n")
    cmd = [sys.executable, "-m", "cabletree.cli", "run", "trees/follow_cable.yaml"]
    out = subprocess.run([*cmd, "--faults", str(f)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert f"{f}:1:" in out.stderr and "gripper_lag_s" in out.stderr
    out = subprocess.run([*cmd, "--arm-speed-scale", "5"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2 and "--arm-speed-scale" in out.stderr


def test_the_fault_grid_keeps_the_issue_cases_and_valid_faults():
    names = [name for name, _ in FAULT_GRID]
    assert {"none", "10% drops", "50 ms latency", "drops + latency"} <= set(names)
    for cond in FAULTS.conditions:
        SimFaults.from_mapping(cond["faults"])  # raises on a bad case
    assert set().union(*(opts for _, opts in FAULT_GRID)) <= set(FAULT_BOUNDS)


def test_gripper_commands_arrive_after_the_lag():
    with SimBackend("usb_nylon", seed=0, tactile=False, randomise=False,
                    faults=SimFaults(gripper_lag_s=0.05)) as sim:
        servo = sim.moving_body.servo
        before = servo.target_half_m
        sim.moving_gripper.command_width(0.05)
        sim.clock.sleep(0.03)
        assert servo.target_half_m == before  # still on the bus
        sim.clock.sleep(0.03)
        assert servo.target_half_m == pytest.approx(0.025)
        fixed_before = sim.fixed_body.target_m
        sim.fixed_gripper.open()
        sim.clock.sleep(0.02)
        assert sim.fixed_body.target_m == fixed_before
        sim.clock.sleep(0.04)
        assert sim.fixed_body.target_m == pytest.approx(0.100)


def _slide(faults: SimFaults, seed: int = 0, speed: float = 0.02) -> np.ndarray:
    with SimBackend("usb_nylon", seed=seed, tactile=False, randomise=False,
                    faults=faults) as sim:
        sim.moving_gripper.open()
        sim.clock.sleep(0.3)
        start = sim.arm.tcp_pose().position
        for _ in range(125):
            sim.arm.set_tcp_velocity([speed, 0, 0, 0, 0, 0], 0.016)
            sim.clock.sleep(0.008)
        moved = sim.arm.tcp_pose().position - start
        sim.clock.sleep(0.3)  # the command ran out
        rest = sim.arm.tcp_pose().position
        sim.clock.sleep(0.5)
        assert np.allclose(sim.arm.tcp_pose().position, rest, atol=1e-5)  # no drift at rest
        return moved


def test_arm_realises_a_share_of_the_command_plus_a_seeded_error():
    exact = _slide(SimFaults())
    scaled = _slide(SimFaults(arm_speed_scale=0.8))
    assert abs(exact[1]) < 1e-4 and abs(exact[2]) < 1e-4
    assert scaled[0] == pytest.approx(0.8 * exact[0], rel=0.03)
    noisy = _slide(SimFaults(arm_noise_m_s=0.005), seed=3)
    again = _slide(SimFaults(arm_noise_m_s=0.005), seed=3)
    other = _slide(SimFaults(arm_noise_m_s=0.005), seed=4)
    assert np.allclose(noisy, again, atol=1e-9)
    assert not np.allclose(noisy, other, atol=1e-5)
    # 1 s of a 5 mm/s error with 0.1 s correlation: a few mm off the straight line
    assert 2e-4 < np.linalg.norm(noisy[1:]) < 1.5e-2


_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                     st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                     st.lists(st.integers(), max_size=2))
_documents = st.one_of(
    st.dictionaries(st.sampled_from([*FAULT_BOUNDS, "tactile", "lag"]), _scalars, max_size=7),
    _scalars)


@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(_documents)
def test_fuzzed_faults_files_raise_only_config_errors(tmp_path, doc):
    path = tmp_path / "faults.yaml"
    path.write_text(yaml.safe_dump(doc, allow_unicode=True))
    try:
        faults = load_faults(path)
    except CabletreeError:
        return
    for name, (lo, hi) in FAULT_BOUNDS.items():
        assert lo <= getattr(faults, name) <= hi


def test_the_shipped_example_faults_file_loads():
    from pathlib import Path

    faults = load_faults(Path(__file__).resolve().parent.parent / "examples" / "faults.yaml")
    assert faults.any and faults.gripper_lag_s == 0.03
