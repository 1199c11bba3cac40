"""``cabletree list`` and ``cabletree run`` (run on the kinematic backend, patched in)."""

from __future__ import annotations

import json

import pytest

from cabletree.cli import main
from cabletree.testing import KinematicBackend

REQUIRED_NAMES = {"FollowCable", "FeedToFixedGripper", "EmergencyRegrasp", "CableAboutToFall",
                  "AtWorkspaceBound", "PlugFelt", "AlignPlug", "InsertPlug", "GraspCable",
                  "OpenGripper", "MoveToJack"}


def test_list_json_has_names_params_with_types_and_defaults_and_ports(capsys):
    assert main(["list", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    by_name = {b["name"]: b for b in data["behaviours"]}
    assert set(by_name) >= REQUIRED_NAMES
    grasp = {p["name"]: p for p in by_name["GraspCable"]["params"]}
    assert grasp["current_ma"]["type"] == "float" and grasp["current_ma"]["default"] == 300.0
    assert grasp["gripper"]["type"] == "enum[moving, fixed]"
    assert by_name["OpenGripper"]["params"][0]["required"] is True
    ports = {p["name"]: p for p in by_name["InsertPlug"]["ports"]}
    assert ports["jack_pose"] == {"name": "jack_pose", "direction": "in", "type": "Pose",
                                  "required": True, "doc": "where the jack is"}
    assert ports["inserted"]["direction"] == "out" and ports["inserted"]["type"] == "bool"
    assert by_name["CableAboutToFall"]["kind"] == "condition"
    assert "timeout" in data["decorators"] and data["composites"]["selector"] == ["memory"]


def test_list_text(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in REQUIRED_NAMES:
        assert f"\n{name} (" in f"\n{out}"


def test_run_refuses_a_tree_whose_skills_are_missing_before_opening_the_robot(
        capsys, monkeypatch):
    from cabletree.skills import context as skill_context

    skill_context.available_skills()  # every skill module imported (they register once)
    monkeypatch.delitem(skill_context.SKILL_FACTORIES, "follow")
    assert main(["run", "trees/follow_cable.yaml", "--backend", "real"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    # The real backend would have needed --hardware: the tree was refused first.
    assert "needs skill 'follow', which is not available yet" in err
    assert "hardware" not in err


@pytest.mark.parametrize("argv, message", [
    (["--cable", "no_such_cable"], "no_such_cable"),
    (["--backend", "real"], "needs a hardware file"),
    (["--speed", "-1"], "--speed must be > 0"),
    (["--max-time", "-3"], "--max-time must be a finite number of seconds > 0"),
    (["--max-time", "nan"], "--max-time must be a finite number of seconds > 0"),
])
def test_run_user_errors_exit_2(tmp_path, capsys, argv, message):
    tree = tmp_path / "t.yaml"
    tree.write_text("cabletree: 1\ntrees:\n  t: {behaviour: Wait, params: {duration_s: 0.1}}\n")
    assert main(["run", str(tree), *argv]) == 2
    assert message in capsys.readouterr().err


def test_run_with_a_bad_cable_file_exits_2_naming_file_and_field(tmp_path, capsys):
    cable = tmp_path / "cable.yaml"
    cable.write_text("length_m: 1.0\ndiameter_m: 0.004\nlinear_density_kg_per_m: -0.03\n"
                     "bending_stiffness_nm2: 3.0e-4\nfriction: 0.6\n")
    assert main(["run", "trees/follow_cable.yaml", "--cable", str(cable)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert f"{cable}:3:" in err and "linear_density_kg_per_m" in err


@pytest.fixture
def patched_backend(monkeypatch):
    opened = []

    def open_backend(kind, cable=None, seed=0, gui=False, hardware=None, sim_options=None):
        backend = KinematicBackend(cable)
        opened.append((kind, seed, backend))
        return backend

    monkeypatch.setattr("cabletree.backends.factory.open_backend", open_backend)
    return opened


def test_run_json_success(tmp_path, capsys, patched_backend):
    tree = tmp_path / "t.yaml"
    tree.write_text("cabletree: 1\ntrees:\n  t:\n    sequence:\n      memory: true\n"
                    "      children:\n"
                    "        - {behaviour: GraspCable, params: {gripper: moving}}\n"
                    "        - {behaviour: OpenGripper, params: {gripper: moving}}\n")
    assert main(["run", str(tree), "--json", "--seed", "7", "--controller", "p",
                 "--cable", "usb_nylon", "--log", str(tmp_path / "log")]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["status"] == "success" and data["seed"] == 7 and data["controller"] == "p"
    assert data["cable"] == "usb_nylon" and data["tree"] == "t"
    (kind, seed, backend), = patched_backend
    assert kind == "sim" and seed == 7 and backend.closed
    assert json.loads((tmp_path / "log" / "summary.json").read_text())["status"] == "success"


def test_run_failure_exits_1_with_a_summary(tmp_path, capsys, patched_backend):
    tree = tmp_path / "t.yaml"
    tree.write_text("cabletree: 1\ntrees:\n  t:\n    timeout:\n      duration_s: 0.2\n"
                    "      child: {behaviour: Wait, params: {duration_s: 1.0}}\n")
    assert main(["run", str(tree)]) == 1
    out = capsys.readouterr().out
    assert "t: FAILURE after 0.2" in out and "controller lqr" in out
