"""The paper's suites: conditions, trial plumbing on the real sim, outputs and JSON shape."""

from __future__ import annotations

import argparse
import json
import types

import cv2
import pytest

from cabletree.bench.experiments import aggregate
from cabletree.bench.paper import SUITES, PaperSuite, run_suites, summarise
from cabletree.bench.trials import PlugWatch
from cabletree.cables import PAPER_CABLES

TINY_TREE = """\
cabletree: 1
trees:
  tiny:
    sequence:
      memory: true
      children:
        - behaviour: GraspCable
        - behaviour: Wait
          params: {duration_s: 0.2}
"""


def test_suites_cover_the_papers_conditions():
    assert [c["controller"] for c in SUITES["controllers"].conditions] == \
        ["open-loop", "open-loop-regrasp", "p", "lqr"]
    assert {c["speed_m_s"] for c in SUITES["velocities"].conditions} >= {0.025, 0.045, 0.065}
    assert [c["cable"] for c in SUITES["cables"].conditions] == list(PAPER_CABLES)
    assert SUITES["insertion"].default_trials >= 20
    faults = {c["fault"] for c in SUITES["faults"].conditions}
    assert {"10% drops", "50 ms latency", "drops + latency"} <= faults


def test_a_condition_shared_by_suites_keeps_its_first_suites_seeds():
    cond = {"tree": "follow_cable.yaml", "controller": "lqr", "cable": "usb_nylon",
            "speed_m_s": 0.025}
    parts = [SUITES[name].trials(5) for name in ("controllers", "velocities", "cables")]
    seeds = [[t.seed for t in ts if t.condition == cond] for ts in parts]
    assert len(seeds[0]) == 5 and seeds[0] == seeds[1] == seeds[2]
    assert len(set(seeds[0])) == 5
    # the other conditions keep their own suite's seeds
    for ts in parts[1:]:
        for t in ts:
            if t.condition != cond:
                assert t.seed_suite is None and t.home == t.suite
    every = [t for ts in parts for t in ts] + SUITES["insertion"].trials(5)
    assert len({t.key for t in every}) == len(every) - 10
    # a user's own suite keeps its own seeds, whatever its conditions
    own = PaperSuite("mine", "a user's suite", [dict(cond)]).trials(1)[0]
    assert own.seed_suite is None and own.seed != seeds[0][0]


def test_trials_run_on_the_sim_and_the_outputs_are_written(tmp_path):
    tree = tmp_path / "tiny.yaml"
    tree.write_text(TINY_TREE)
    suite = PaperSuite("tiny", "a tiny suite", [
        {"tree": str(tree), "controller": "p", "cable": "usb_nylon", "speed_m_s": 0.025}])
    args = argparse.Namespace(trials=2, jobs=1, out=str(tmp_path / "out"), executor="local",
                              scheduler=None, report=str(tmp_path / "docs" / "results.md"),
                              max_time=5.0, no_progress=True, reference_s=0.3)
    result = run_suites([suite], args)
    assert len(result["trials"]) == 2
    for t in result["trials"]:
        assert t["status"] == "success" and t["suite"] == "tiny"
        for key in ("followed_fraction", "regrasps", "emergency_regrasps",
                    "distance_per_regrasp_m", "mean_speed_m_s", "plug_detected", "inserted",
                    "sim_time_s", "wall_time_s", "seed", "cable", "controller",
                    "plug_detect_error_m", "false_plug_detection"):
            assert key in t
        assert t["plug_detect_error_m"] is None and t["false_plug_detection"] is False
        assert t["trajectory"] and len(t["trajectory"][0]) == 3
    assert result["trials"][0]["seed"] != result["trials"][1]["seed"]
    (agg,) = result["aggregates"]
    assert agg["trials"] == 2 and agg["controller"] == "p" and agg["cable"] == "usb_nylon"
    out = tmp_path / "out"
    saved = json.loads((out / "results.json").read_text())["trials"]
    assert [t["seed"] for t in saved] == [t["seed"] for t in result["trials"]]
    assert "Command:" in (out / "report.md").read_text()
    docs = (tmp_path / "docs" / "results.md").read_text()
    assert "results_images/tiny_metrics.png" in docs
    assert cv2.imread(str(tmp_path / "docs" / "results_images" / "tiny_metrics.png")) is not None
    assert "tiny" in summarise(result)
    # the machine's speed, measured before and after, and this run's wall time
    machine, run = result["machine"], result["run"]
    assert machine["cpus"] >= 1 and machine["cpu"]
    for when in ("before", "after"):
        assert machine[when]["reference_s"] == pytest.approx(0.3, abs=0.01)
        assert machine[when]["physics_real_time_factor"] > 0
    assert run["trials_run"] == 2 and run["trials_reused"] == 0 and run["wall_time_s"] > 0
    assert json.loads((out / "results.json").read_text())["run"] == run
    assert "2 trials in" in (out / "report.md").read_text()
    assert "Machine:" in summarise(result)
    # resuming: nothing runs again, same records
    args.reference_s = 0.0
    again = run_suites([suite], args)
    assert [t["wall_time_s"] for t in again["trials"]] == \
        [t["wall_time_s"] for t in result["trials"]]
    assert again["run"]["trials_run"] == 0 and again["run"]["trials_reused"] == 2
    assert "before" not in again["machine"]
    assert "speed not measured" in (out / "report.md").read_text()
    runs = json.loads((out / "results.json").read_text())["runs"]
    assert [r["trials_run"] for r in runs] == [2, 0]  # the first run's record survives
    assert runs[0]["machine"]["before"]["physics_real_time_factor"] > 0


def test_a_faults_file_reaches_every_trial_of_a_suite(tmp_path):
    tree = tmp_path / "tiny.yaml"
    tree.write_text(TINY_TREE)
    faults = tmp_path / "faults.yaml"
    faults.write_text("gripper_lag_s: 0.02\narm_speed_scale: 0.9\n")
    suite = PaperSuite("tiny", "a tiny suite", [
        {"tree": str(tree), "controller": "p", "cable": "usb_nylon", "speed_m_s": 0.025}])
    args = argparse.Namespace(trials=1, jobs=1, out=str(tmp_path / "out"), executor="local",
                              scheduler=None, report=None, max_time=5.0, no_progress=True,
                              faults=str(faults))
    (trial,) = run_suites([suite], args)["trials"]
    assert trial["status"] == "success"
    assert trial["faults"] == {"gripper_lag_s": 0.02, "arm_speed_scale": 0.9}


class _Plug:
    def __init__(self) -> None:
        self.detected = False


class _Context:
    """What PlugWatch reads: the plug skill (if created) and the backend's truth."""

    def __init__(self, ahead_m: float | None):
        self.plug = _Plug()
        self.backend = types.SimpleNamespace(
            truth=types.SimpleNamespace(housing_ahead_m=lambda: ahead_m))

    def existing(self, name: str):
        return self.plug if name == "plug" else None


@pytest.mark.parametrize("ahead_m, false", [(0.002, False), (-0.004, False), (0.009, True),
                                            (None, True)])
def test_plug_watch_scores_the_first_detection(ahead_m, false):
    watch = PlugWatch()
    ctx = _Context(ahead_m)
    watch(None, ctx, 0.0)
    assert watch.to_json() == {"plug_detect_error_m": None, "false_plug_detection": False}
    ctx.plug.detected = True
    watch(None, ctx, 0.1)
    ctx.backend.truth.housing_ahead_m = lambda: -1.0  # later readings do not count
    watch(None, ctx, 0.2)
    assert watch.to_json() == {"plug_detect_error_m": ahead_m, "false_plug_detection": false}


def test_aggregate_counts_false_plug_detections_and_the_largest_error():
    recs = [{"controller": "lqr", "cable": "headphone", "speed_m_s": 0.025, "status": "success",
             "plug_detect_error_m": e, "false_plug_detection": f}
            for e, f in ((0.001, False), (-0.003, False), (None, False), (0.008, True))]
    (row,) = aggregate(recs)
    assert row["false_plug_detection"] == pytest.approx(0.25)
    assert row["plug_detect_error_max_abs_m"] == pytest.approx(0.008)
    assert row["plug_detect_error_m"] == pytest.approx((0.001 - 0.003 + 0.008) / 3)


def _bench_args(argv: list[str]) -> argparse.Namespace:
    from cabletree.cli import build_parser
    return build_parser().parse_args(["bench", *argv])


def test_the_insertion_suite_sweeps_the_clearances_it_is_given():
    suite = SUITES["insertion"]
    nominal = suite.trials(2, _bench_args(["insertion", "--trials", "2"]))
    assert {t.condition["jack_clearance_m"] for t in nominal} == {1e-4}
    swept = suite.trials(2, _bench_args(["insertion", "--clearances", "5e-5,1e-4,3e-4"]))
    assert [t.condition["jack_clearance_m"] for t in swept] == [5e-5, 5e-5, 1e-4, 1e-4,
                                                                3e-4, 3e-4]
    # the nominal clearance keeps its seeds; the others get their own
    assert [t.seed for t in swept[2:4]] == [t.seed for t in nominal]
    assert len({t.seed for t in swept}) == 6
    # bench all has no sweep option: its insertion part stays nominal
    assert all(t.condition["jack_clearance_m"] == 1e-4
               for t in suite.trials(1, _bench_args(["all"])))


@pytest.mark.parametrize("bad", ["0", "-1e-4", "abc", "1e-4,,3e-4", "inf"])
def test_a_bad_clearance_list_exits_2_naming_it(bad, capsys):
    from cabletree.cli import main
    with pytest.raises(SystemExit) as exc:
        main(["bench", "insertion", "--clearances", bad])
    assert exc.value.code == 2
    assert "--clearances" in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["-1", "nan"])
def test_a_bad_reference_time_exits_2_before_any_trial(bad, tmp_path, capsys):
    from cabletree.cli import main
    out = tmp_path / "out"
    assert main(["bench", "controllers", "--trials", "1", "--out", str(out), "--no-progress",
                 "--reference-s", bad]) == 2
    assert "--reference-s" in capsys.readouterr().err
    assert not list(out.glob("trials/*.json"))


@pytest.mark.parametrize("where", ["directory", "under a file"])
def test_a_report_that_cannot_be_written_exits_2_before_any_trial(where, tmp_path, capsys):
    from cabletree.cli import main
    out = tmp_path / "out"
    (tmp_path / "docs").mkdir()
    (tmp_path / "plain").write_text("")
    report = tmp_path / "docs" if where == "directory" else tmp_path / "plain" / "r.md"
    assert main(["bench", "controllers", "--trials", "1", "--out", str(out), "--no-progress",
                 "--report", str(report)]) == 2
    err = capsys.readouterr().err
    assert str(report) in err and "report" in err
    assert not list(out.glob("trials/*.json"))


def test_the_machine_reference_refuses_an_empty_episode():
    from cabletree.bench.speed import machine_reference
    with pytest.raises(ValueError, match="duration"):
        machine_reference(0.0)
