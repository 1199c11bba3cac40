"""Tree files: validation with located messages, the shipped trees, ports and namespaces."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import py_trees
import pytest

from cabletree.cli import main
from cabletree.errors import TreeError
from cabletree.tree_loader import load_trees
from cabletree.types import Pose

ROOT = Path(__file__).resolve().parents[1]
BAD = sorted((ROOT / "tests" / "trees_bad").glob("*.yaml"))
GOOD = sorted((ROOT / "trees").glob("*.yaml")) + sorted(
    (ROOT / "trees" / "subtrees").glob("*.yaml"))
EXPECT = re.compile(rb"^# expect: (?:(\S+\.yaml):)?(\d+):(\d+) (.*)$")


def expectation(path: Path) -> tuple[Path, int, int, str]:
    m = EXPECT.match(path.read_bytes().split(b"\n", 1)[0])
    assert m, f"{path.name} lacks its '# expect: line:col message' header"
    where = path.parent / m.group(1).decode() if m.group(1) else path
    return where, int(m.group(2)), int(m.group(3)), m.group(4).decode()


def test_the_bad_set_is_large_enough():
    assert len(BAD) >= 15


@pytest.mark.parametrize("path", BAD, ids=[p.stem for p in BAD])
def test_check_rejects_malformed_tree_with_location(path, capsys):
    where, line, col, message = expectation(path)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert lines and all(re.match(r"^\S+\.yaml:\d+:\d+: ", ln) for ln in lines), err
    assert f"{where}:{line}:{col}: {message}" in err, err


def test_check_cli_process_rejects_all_bad_files_without_traceback():
    out = subprocess.run([sys.executable, "-m", "cabletree.cli", "check", *map(str, BAD)],
                         capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    located = [ln for ln in out.stderr.splitlines() if re.match(r"^\S+\.yaml:\d+:\d+: ", ln)]
    files = {ln.split(":", 1)[0] for ln in located}
    assert len(files) >= len(BAD) - 1  # imports_broken reports inside syntax_error.yaml


@pytest.mark.parametrize("path", GOOD, ids=[p.stem for p in GOOD])
def test_shipped_trees_check_clean(path, capsys):
    assert main(["check", str(path)]) == 0
    assert f"{path}: ok" in capsys.readouterr().out


def test_every_problem_of_a_file_is_reported(tmp_path):
    f = tmp_path / "many.yaml"
    f.write_text("cabletree: 1\n"
                 "trees:\n"
                 "  t:\n"
                 "    sequence:\n"
                 "      memory: yes please\n"
                 "      children:\n"
                 "        - behaviour: GraspCabel\n"
                 "        - behaviour: Wait\n"
                 "          params: {duration_s: -1.0}\n"
                 "        - subtree: nowhere\n")
    with pytest.raises(TreeError) as info:
        load_trees(f)
    lines = [(loc.line, msg) for loc, msg in info.value.problems]
    assert [ln for ln, _ in lines] == [5, 7, 9, 10], lines
    assert "memory" in lines[0][1] and "GraspCabel" in lines[1][1]
    assert "duration_s" in lines[2][1] and "nowhere" in lines[3][1]


def test_headphone_tree_structure_follows_the_issue():
    root = load_trees(ROOT / "trees" / "headphone_insertion.yaml").build()
    leaves = [n.name for n in root.iterate() if not n.children]
    order = ["grip next to the fixed gripper", "FollowCable", "plug in the grip",
             "release the fixed gripper", "move over the jack", "AlignPlug", "InsertPlug",
             "ease the grip", "let the pin settle"]
    assert [leaves.index(n) for n in order] == sorted(leaves.index(n) for n in order)
    names = {type(n).__name__ for n in root.iterate()}
    assert {"CableAboutToFall", "EmergencyRegrasp", "AtWorkspaceBound",
            "FeedToFixedGripper", "PlugFelt", "BackendTimeout"} <= names


def test_subtree_instances_get_their_own_namespace_and_only_declared_ports_cross(load_tree):
    root = load_tree("""
        cabletree: 1
        trees:
          main:
            sequence:
              memory: true
              children:
                - {subtree: probe, name: first, ports: {result: "{shared}"}}
                - {subtree: probe, name: second}
          probe:
            ports: {result: out}
            root:
              sequence:
                memory: true
                children:
                  - behaviour: AtWorkspaceBound
                    ports: {travelled_m: "{result}"}
                  - behaviour: AtWorkspaceBound
                    ports: {travelled_m: "{scratch}"}
        """)
    keys = [n._get_blackboard_key("travelled_m") for n in root.iterate()
            if type(n).__name__ == "AtWorkspaceBound"]
    assert keys == ["/shared", "/first/scratch", "/second/result", "/second/scratch"]


def test_constants_and_references_reach_the_ports(load_tree):
    root = load_tree("""
        cabletree: 1
        trees:
          t:
            sequence:
              memory: true
              children:
                - behaviour: AlignPlug
                  ports: {jack_pose: [0.3, 0.1, 0.1, 0, 0, 0]}
                - behaviour: InsertPlug
                  ports: {jack_pose: "{/calibrated/jack}"}
        """)
    align, insert = root.children
    assert align.get_input("jack_pose") == Pose(0.3, 0.1, 0.1)
    assert insert._get_blackboard_key("jack_pose") == "/calibrated/jack"
    py_trees.blackboard.Blackboard.set("/calibrated/jack", Pose(1, 2, 3))
    assert insert.get_input("jack_pose") == Pose(1, 2, 3)


def test_constant_through_a_subtree_port_is_type_checked_on_build(tmp_path, capsys):
    f = tmp_path / "t.yaml"
    f.write_text("cabletree: 1\n"
                 "trees:\n"
                 "  main: {subtree: inner, ports: {pose: not a pose}}\n"
                 "  inner:\n"
                 "    ports: {pose: in}\n"
                 "    root: {behaviour: AlignPlug, ports: {jack_pose: \"{pose}\"}}\n")
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert f"{f}:3:40: port 'jack_pose' of 'AlignPlug' (wired at {f}:6:53): expects Pose" in err


def test_import_paths_are_relative_to_the_importing_file(tmp_path, load_tree):
    root = load_tree("""
        cabletree: 1
        import: [lib/a.yaml]
        trees:
          t: {subtree: from_b}
        """, files={"lib/a.yaml": "cabletree: 1\nimport: [sub/b.yaml]\ntrees:\n"
                                  "  from_a: {behaviour: Wait, params: {duration_s: 1}}\n",
                    "lib/sub/b.yaml": "cabletree: 1\nimport: [../a.yaml]\ntrees:\n"
                                      "  from_b: {subtree: from_a}\n"})
    assert root.name == "Wait" and root.params == {"duration_s": 1.0}


def test_main_defaults_to_the_first_tree_and_can_be_named(load_tree):
    text = """
        cabletree: 1
        {main}
        trees:
          one: {{behaviour: Wait, params: {{duration_s: 1.0}}}}
          two: {{behaviour: Wait, name: second, params: {{duration_s: 2.0}}}}
        """
    assert load_tree(text.format(main="")).params["duration_s"] == 1.0
    assert load_tree(text.format(main="main: two")).name == "second"


def test_show_ascii_and_dot(capsys):
    path = str(ROOT / "trees" / "follow_cable.yaml")
    assert main(["show", path]) == 0
    out = capsys.readouterr().out
    assert "follow cable" in out and "FollowCable" in out and "EmergencyRegrasp" in out
    assert main(["show", path, "--dot"]) == 0
    dot = capsys.readouterr().out
    assert dot.lstrip().startswith("digraph") and "FeedToFixedGripper" in dot


def test_show_ports_lists_the_wiring(capsys):
    assert main(["show", str(ROOT / "trees" / "headphone_insertion.yaml"), "--ports"]) == 0
    out = capsys.readouterr().out
    assert "jack_pose -> /jack_pose" in out and "jack_pose <- /jack_pose" in out
    assert "travelled_m -> /follow_to_end/regular_regrasp/travelled_m" in out
    assert "inserted -> /inserted" in out


def test_constants_of_two_trees_built_in_one_process_do_not_collide(load_tree):
    text = """
        cabletree: 1
        trees:
          t: {{behaviour: AlignPlug, ports: {{jack_pose: [{x}, 0, 0, 0, 0, 0]}}}}
        """
    first, second = load_tree(text.format(x=0.1)), load_tree(text.format(x=0.2))
    assert first.get_input("jack_pose").x == 0.1 and second.get_input("jack_pose").x == 0.2


def test_the_old_import_path_names_the_same_objects():
    import cabletree.tree_loader
    import cabletree.trees

    assert cabletree.tree_loader.load_trees is cabletree.trees.load_trees
    assert cabletree.tree_loader.TreeSet is cabletree.trees.TreeSet
    assert set(cabletree.tree_loader.__all__) == set(cabletree.trees.__all__)
