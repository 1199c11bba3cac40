"""BehaviorTree.CPP v4 XML: ``cabletree export``, loading XML wherever a tree file goes, and
the round trip YAML -> XML -> the same specs."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest

from cabletree.behaviours import registry
from cabletree.cli import main
from cabletree.errors import TreeError
from cabletree.trees import load_trees
from cabletree.trees.btcpp_export import export_btcpp
from cabletree.trees.btcpp_names import BUILTIN_IDS

ROOT = Path(__file__).resolve().parents[1]
TREES = sorted((ROOT / "trees").glob("*.yaml")) + sorted((ROOT / "trees" / "subtrees").glob(
    "*.yaml"))
BAD = ROOT / "tests" / "trees_bad"
MODEL_TAGS = ("Action", "Condition", "Control", "Decorator")

EVERY_NODE = """\
cabletree: 1
main: every
trees:
  every:
    parallel:
      policy: success_on_all
      children:
        - sequence:
            memory: false
            children:
              - retry: {num_failures: 2, child: {behaviour: PlugFelt, params: {min_width_m: 0.004}}}
              - repeat: {num_success: -1, child: {behaviour: CableAboutToFall}}
        - selector:
            memory: true
            name: choose
            children:
              - timeout: {duration_s: 0.0005, child: {behaviour: Wait, params: {duration_s: 1}}}
              - timeout: {duration_s: 2.5, child: {behaviour: OpenGripper,
                                                     params: {gripper: fixed}}}
              - oneshot: {child: {behaviour: TcpAbove}}
              - oneshot: {policy: on_successful_completion, child: {behaviour: TcpAbove}}
        - parallel:
            policy: success_on_all
            synchronise: false
            children:
              - inverter: {child: {behaviour: CableAboutToFall}}
              - success_is_running: {child: {behaviour: CableAboutToFall}}
              - success_is_failure: {child: {behaviour: CableAboutToFall}}
        - parallel:
            policy: success_on_one
            children:
              - failure_is_success: {child: {behaviour: CableAboutToFall}}
              - failure_is_running: {child: {behaviour: CableAboutToFall}}
              - running_is_failure: {child: {behaviour: CableAboutToFall}}
              - running_is_success: {child: {behaviour: CableAboutToFall}}
        - behaviour: InsertPlug
          params: {search: false, depth_m: 0.01}
          ports: {jack_pose: [0.1, 0.2, 0.3, 0, 0, 0], inserted: "{/done}"}
        - behaviour: MoveBy
          params: {offset_m: [0, 0, 0.01]}
        - subtree: grip
          name: grip_1
          ports: {width: 0.002, held: "{held}"}
  grip:
    doc: Grip with the moving gripper.
    ports:
      width: {direction: in, default: 0.001, doc: finger opening}
      held: out
    root:
      behaviour: GraspCable
      params: {current_ma: 250}
      ports: {width_m: "{held}"}
"""


def _plain(value: Any) -> Any:
    """Specs without where they stood (the file, lines and columns differ by format)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items() if k not in ("loc", "file", "target_loc")}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
        return type(value).__name__, _plain(fields)
    return value


def _export(path: Path, out: Path) -> ET.Element:
    assert main(["export", str(path), "--format", "btcpp", "--out", str(out)]) == 0
    return ET.fromstring(out.read_text())


@pytest.mark.parametrize("name", ["headphone_insertion", "follow_cable"])
def test_export_is_btcpp_4_with_every_node_declared_and_checks(name, tmp_path, capsys):
    out = tmp_path / f"{name}.xml"
    doc = _export(ROOT / "trees" / f"{name}.yaml", out)
    assert doc.tag == "root" and doc.get("BTCPP_format") == "4"
    assert doc.get("main_tree_to_execute") == name
    declared = {m.get("ID") for m in doc.find("TreeNodesModel") if m.tag in MODEL_TAGS}
    trees = {t.get("ID"): t for t in doc.findall("BehaviorTree")}
    assert name in trees and len(trees) == len(load_trees(ROOT / "trees" / f"{name}.yaml").trees)
    used = set()
    for tree in trees.values():
        assert len(tree) == 1
        for node in tree.iter():
            if node is tree:
                continue
            used.add(node.tag)
            if node.tag == "SubTree":
                assert node.get("ID") in trees
            else:
                assert node.tag in BUILTIN_IDS or node.tag in declared, node.tag
    assert used - BUILTIN_IDS == declared  # no more declared than used
    capsys.readouterr()
    assert main(["check", str(out)]) == 0
    assert f"{out}: ok ({len(trees)} trees, main '{name}')" in capsys.readouterr().out


def test_export_writes_params_as_attributes_and_ports_as_remappings(tmp_path):
    doc = _export(ROOT / "trees" / "headphone_insertion.yaml", tmp_path / "h.xml")
    main_tree = next(t for t in doc.findall("BehaviorTree") if t.get("ID") ==
                     "headphone_insertion")
    squeeze = main_tree.find(".//GraspCable[@name='squeeze the plug']")
    assert squeeze.attrib == {"name": "squeeze the plug", "current_ma": "800.0",
                              "min_object_width_m": "0.003", "timeout_s": "8.0"}
    move = main_tree.find(".//MoveToJack")
    assert move.get("offset_m") == "0.0;0.0;0.06" and move.get("jack_pose") == "{jack_pose}"
    insert = main_tree.find(".//SubTree[@ID='align_and_insert']")
    assert insert.get("jack_pose") == "{jack_pose}" and insert.get("inserted") == "{inserted}"
    model = doc.find("TreeNodesModel/SubTree[@ID='align_and_insert']")
    ports = {p.get("name"): p.tag for p in model if p.tag.endswith("_port")}
    assert ports == {"jack_pose": "input_port", "inserted": "output_port"}
    timeouts = doc.findall(".//BehaviorTree[@ID='align_and_insert']//Timeout")
    assert [t.get("msec") for t in timeouts] == ["15000", "61000"]
    fallback = doc.find(".//BehaviorTree[@ID='follow_to_end']/ReactiveFallback")
    assert fallback is not None and fallback.get("name") == "follow to the end"


@pytest.mark.parametrize("path", TREES, ids=lambda p: p.name)
def test_export_round_trips_to_the_same_trees(path, tmp_path):
    yaml_trees = load_trees(path)
    out = tmp_path / "trees.xml"
    out.write_text(export_btcpp(yaml_trees.trees, yaml_trees.main))
    xml_trees = load_trees(out)
    assert list(xml_trees.trees) == list(yaml_trees.trees)
    assert xml_trees.main == yaml_trees.main
    assert _plain(xml_trees.trees) == _plain(yaml_trees.trees)
    assert xml_trees.files == [str(out)]


def test_every_composite_decorator_and_value_type_round_trips(tmp_path):
    src = tmp_path / "every.yaml"
    src.write_text(EVERY_NODE)
    yaml_trees = load_trees(src)
    out = tmp_path / "every.xml"
    text = export_btcpp(yaml_trees.trees, yaml_trees.main)
    out.write_text(text)
    xml_trees = load_trees(out)
    assert _plain(xml_trees.trees) == _plain(yaml_trees.trees)
    for name in xml_trees.trees:
        xml_trees.build(None, name)
    doc = ET.fromstring(text)
    customs = {m.get("ID"): m.tag for m in doc.find("TreeNodesModel") if m.tag in MODEL_TAGS
               and m.get("ID") not in registry.load_all()}
    assert customs == {"TimeoutSeconds": "Decorator", "OneShot": "Decorator",
                       "ParallelUnsynchronised": "Control", "FailureIsRunning": "Decorator",
                       "RunningIsFailure": "Decorator", "RunningIsSuccess": "Decorator"}
    assert doc.find(".//RunOnce").get("then_skip") == "false"
    assert doc.find(".//Repeat").get("num_cycles") == "-1"
    parallels = [(p.get("success_count"), p.get("failure_count"))
                 for p in doc.iter("Parallel")]
    assert parallels == [("-1", "1"), ("1", "1")]
    assert doc.find(".//InsertPlug").get("jack_pose") == "0.1;0.2;0.3;0.0;0.0;0.0"


def test_export_refuses_a_parameter_and_a_port_of_one_name_both_set(tmp_path, capsys):
    src = tmp_path / "both.yaml"
    src.write_text("cabletree: 1\ntrees:\n  t:\n    behaviour: GraspCable\n"
                   "    params: {width_m: 0.001}\n    ports: {width_m: \"{w}\"}\n")
    assert main(["export", str(src), "--out", str(tmp_path / "both.xml")]) == 2
    err = capsys.readouterr().err
    assert f"{src}:6:" in err and "sets both its parameter and its port 'width_m'" in err
    assert not (tmp_path / "both.xml").exists()


def test_palette_declares_every_registered_behaviour_with_params_and_ports(tmp_path):
    out = tmp_path / "palette.xml"
    assert main(["export", "--format", "palette", "--out", str(out)]) == 0
    doc = ET.fromstring(out.read_text())
    assert doc.get("BTCPP_format") == "4" and doc.find("BehaviorTree") is None
    models = {m.get("ID"): m for m in doc.find("TreeNodesModel")}
    for spec in registry.load_all().values():
        model = models[spec.name]
        assert model.tag == ("Condition" if spec.kind == "condition" else "Action")
        ports = {p.get("name"): p for p in model if p.tag.endswith("_port")}
        for param in spec.params:
            assert ports[param.name].get("default") == (
                None if param.required or param.default is None
                else ports[param.name].get("default"))
        assert set(ports) == {p.name for p in spec.params} | {p.name for p in spec.ports()}
    grasp = {p.get("name"): p for p in models["GraspCable"] if p.tag.endswith("_port")}
    assert grasp["current_ma"].attrib == {"name": "current_ma", "type": "double",
                                          "default": "300.0"}
    assert grasp["width_m"].tag == "inout_port"  # a parameter and an output port
    insert = {p.get("name"): p for p in models["InsertPlug"] if p.tag.endswith("_port")}
    assert insert["jack_pose"].tag == "input_port" and insert["jack_pose"].get("type") == "Pose"
    assert insert["inserted"].tag == "output_port" and insert["inserted"].get("type") == "bool"


@pytest.mark.parametrize("name, line, message", [
    ("unclosed.xml", 5, "XML syntax error: mismatched tag"),
    ("unknown_node.xml", 4, "unknown node 'GraspCabel' (did you mean 'GraspCable'?)"),
    ("entity_expansion.xml", 2, "document type declarations (DOCTYPE) are not allowed"),
    ("external_entity.xml", 2, "document type declarations (DOCTYPE) are not allowed"),
    ("undefined_entity.xml", 3, "XML syntax error: undefined entity"),
    ("missing_subtree.xml", 5, "unknown subtree 'follow_to_nowhere'"),
    ("bad_values.xml", 5, "'RetryUntilSuccessful': 'num_attempts' must be >= 1, got 0"),
])
def test_check_rejects_malformed_xml_with_its_location(name, line, message, capsys):
    path = BAD / name
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert any(row.startswith(f"{path}:{line}:") and row.endswith(message)
               for row in err.splitlines()), err


def test_every_problem_of_a_file_is_reported_each_at_its_element():
    with pytest.raises(TreeError) as caught:
        load_trees(BAD / "bad_values.xml")
    found = [(loc.line, loc.column, msg) for loc, msg in caught.value.problems]
    assert found == [
        (4, 7, "parameter 'current_ma' expects float, got str 'lots'"),
        (4, 7, "parameter 'gripper' must be one of moving, fixed, got 'sideways'"),
        (5, 7, "'RetryUntilSuccessful': 'num_attempts' must be >= 1, got 0"),
        (6, 9, "behaviour 'OpenGripper' needs parameter 'gripper' (enum[moving, fixed])"),
        (8, 7, "'Timeout' needs msec=\"...\""),
        (9, 9, "behaviour 'InsertPlug' has no parameter or port 'colour' (parameters and ports: "
               "depth_m, speed_m_s, max_force_n, timeout_s, search, centring, jack_pose, "
               "inserted)"),
    ]


def test_a_billion_laughs_is_refused_before_any_expansion(tmp_path):
    entities = "".join(f'<!ENTITY e{i} "{f"&e{i - 1};" * 10}">' for i in range(1, 10))
    bomb = tmp_path / "bomb.xml"
    bomb.write_text(f'<?xml version="1.0"?><!DOCTYPE root [<!ENTITY e0 "lol">{entities}]>'
                    '<root BTCPP_format="4"><BehaviorTree ID="t"><Wait name="&e9;" '
                    'duration_s="1"/></BehaviorTree></root>')
    with pytest.raises(TreeError) as caught:
        load_trees(bomb)
    assert [m for _, m in caught.value.problems] == [
        "document type declarations (DOCTYPE) are not allowed"]


GROOT2_STYLE = """\
<?xml version="1.0" encoding="UTF-8"?>
<root BTCPP_format="4">
  <include path="grip.xml"/>
  <BehaviorTree ID="MainTree">
    <Sequence>
      <SubTree ID="Grip" current="{squeeze}" _autoremap="false"/>
      <Action ID="Wait" name="rest" duration_s="0.5"/>
      <Condition ID="PlugFelt"/>
    </Sequence>
  </BehaviorTree>
  <TreeNodesModel>
    <Action ID="Wait"><input_port name="duration_s" type="double"/></Action>
  </TreeNodesModel>
</root>
"""
GRIP = """\
<root BTCPP_format="4">
  <BehaviorTree ID="Grip">
    <GraspCable gripper="fixed" current_ma="250" width_m="{width}"/>
  </BehaviorTree>
  <TreeNodesModel>
    <SubTree ID="Grip">
      <input_port name="current" default="300">squeeze current</input_port>
      <output_port name="width"/>
      <description>Grip the cable.</description>
    </SubTree>
  </TreeNodesModel>
</root>
"""


def test_groot2_style_xml_with_includes_explicit_nodes_and_subtree_models(tmp_path):
    (tmp_path / "main.xml").write_text(GROOT2_STYLE)
    (tmp_path / "grip.xml").write_text(GRIP)
    trees = load_trees(tmp_path / "main.xml")
    assert trees.main == "MainTree"  # the first tree of the main file, as in YAML
    assert list(trees.trees) == ["Grip", "MainTree"]
    grip = trees.trees["Grip"]
    assert grip.doc == "Grip the cable."
    assert grip.ports["current"].direction == "in" and grip.ports["current"].default == 300
    assert grip.ports["current"].doc == "squeeze current"
    assert grip.root.params["current_ma"] == 250.0 and grip.root.ports["width_m"].ref == "width"
    seq = trees.trees["MainTree"].root
    assert [c.kind for c in seq.children] == ["subtree", "behaviour", "behaviour"]
    assert seq.children[1].name == "rest" and seq.children[1].params == {"duration_s": 0.5}
    assert seq.options == {"memory": True}
    root = trees.build(None, "MainTree")
    assert [n.name for n in root.children] == ["GraspCable", "rest", "PlugFelt"]


def test_xml_is_recognised_by_its_content_and_shown_like_the_yaml(tmp_path, capsys):
    src = ROOT / "trees" / "follow_cable.yaml"
    exported = tmp_path / "follow.xml"
    _export(src, exported)
    no_extension = tmp_path / "follow.tree"
    shutil.copy(exported, no_extension)
    capsys.readouterr()
    unique = re.compile(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")
    assert main(["show", str(src), "--ports"]) == 0
    from_yaml = unique.sub("ID", capsys.readouterr().out)  # unwired outputs' own keys
    assert main(["show", str(no_extension), "--ports"]) == 0
    assert unique.sub("ID", capsys.readouterr().out) == from_yaml


def _run_json(argv: list[str], capsys) -> dict[str, Any]:
    main(argv)
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("wall_time_s", "cpu_time_s"):
        result.pop(key)
    return result


def test_the_exported_xml_runs_like_the_yaml_on_the_kinematic_backend(tmp_path, capsys):
    pytest.importorskip("cabletree_example_plugin",
                        reason="install examples/plugin (pip install -e examples/plugin)")
    src = ROOT / "trees" / "follow_cable.yaml"
    exported = tmp_path / "follow_cable.xml"
    _export(src, exported)
    argv = ["--backend", "kinematic", "--seed", "3", "--max-time", "20", "--json"]
    from_yaml = _run_json(["run", str(src), *argv], capsys)
    from_xml = _run_json(["run", str(exported), *argv], capsys)
    assert from_yaml["ticks"] > 100 and from_yaml["status"] in ("success", "failure")
    assert from_xml == from_yaml


@pytest.mark.slow
def test_the_exported_xml_follows_the_cable_like_the_yaml_in_the_simulator(tmp_path, capsys):
    src = ROOT / "trees" / "follow_cable.yaml"
    exported = tmp_path / "follow_cable.xml"
    _export(src, exported)
    argv = ["--seed", "1", "--json"]
    from_xml = _run_json(["run", str(exported), *argv], capsys)
    assert from_xml["status"] == "success" and from_xml["followed_fraction"] >= 0.95
    from_yaml = _run_json(["run", str(src), *argv], capsys)
    assert from_xml == from_yaml
