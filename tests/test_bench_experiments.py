"""The experiment runner: seeding, executors, resuming, aggregates, report and plots."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from cabletree.bench.experiments import (
    Trial,
    aggregate,
    condition_label,
    metrics_figure,
    plot_metrics,
    plot_trajectories,
    run_trials,
    trial_seed,
    write_report,
)

FN = "bench_dummy_trials:dummy_trial"
HERE = str(Path(__file__).parent)


def trials():
    return [Trial("demo", {"controller": c, "cable": "usb_nylon", "speed_m_s": 0.025}, i)
            for c in ("lqr", "p") for i in range(3)]


def test_seed_depends_on_identity_only():
    a = trial_seed("s", {"controller": "lqr", "speed_m_s": 0.025}, 1)
    assert a == trial_seed("s", {"speed_m_s": 0.025, "controller": "lqr"}, 1)
    assert a != trial_seed("s", {"controller": "lqr", "speed_m_s": 0.025}, 2)
    assert a != trial_seed("t", {"controller": "lqr", "speed_m_s": 0.025}, 1)


def test_results_do_not_depend_on_jobs(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(HERE)
    serial = run_trials(trials(), FN, tmp_path / "a", jobs=1, progress=False)
    parallel = run_trials(trials(), FN, tmp_path / "b", jobs=2, progress=False)
    assert [r["followed_fraction"] for r in serial] == [r["followed_fraction"] for r in parallel]
    assert json.loads((tmp_path / "a" / "results.json").read_text())["trials"][0]["seed"] == \
        serial[0]["seed"]


@pytest.mark.skipif(not os.path.exists("/proc/self/environ"), reason="needs Linux /proc")
def test_local_workers_start_with_one_blas_thread_unless_the_user_chose(tmp_path, monkeypatch):
    # NumPy's BLAS reads its thread count on import, before any trial runs: the variable
    # must be in the worker's environment from its start, not set by the trial
    monkeypatch.syspath_prepend(HERE)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    ts = [Trial("env", {"controller": "lqr", "cable": "usb_nylon", "speed_m_s": 0.025,
                        "names": ["OMP_NUM_THREADS"]}, i) for i in range(2)]
    out = run_trials(ts, "bench_dummy_trials:environment_trial", tmp_path / "a", jobs=2,
                     progress=False)
    assert [r["start_env"]["OMP_NUM_THREADS"] for r in out] == ["1", "1"]
    assert "OMP_NUM_THREADS" not in os.environ  # the bench's own process is left as it was
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    out = run_trials(ts, "bench_dummy_trials:environment_trial", tmp_path / "b", jobs=2,
                     progress=False)
    assert [r["start_env"]["OMP_NUM_THREADS"] for r in out] == ["3", "3"]
    assert os.environ["OMP_NUM_THREADS"] == "3"
    monkeypatch.delenv("OMP_NUM_THREADS")
    pytest.importorskip("distributed")
    out = run_trials(ts, "bench_dummy_trials:environment_trial", tmp_path / "c", jobs=2,
                     executor="dask", progress=False)
    assert [r["start_env"]["OMP_NUM_THREADS"] for r in out] == ["1", "1"]
    assert "OMP_NUM_THREADS" not in os.environ


def test_rerun_skips_finished_trials_and_a_crash_is_a_result(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(HERE)
    ts = trials()[:2]
    run_trials(ts, FN, tmp_path, progress=False)
    # mark a finished trial so that a rerun would overwrite it if it ran it again
    f = tmp_path / "trials" / f"{ts[0].key}.json"
    rec = json.loads(f.read_text())
    rec["followed_fraction"] = -1.0
    f.write_text(json.dumps(rec))
    (tmp_path / "trials" / f"{ts[1].key}.json").write_text("{ broken")  # damaged: rerun it
    crash = Trial("demo", {"controller": "x", "cable": "c", "speed_m_s": 0.1, "crash": True})
    out = run_trials([*ts, crash], FN, tmp_path, progress=False)
    assert out[0]["followed_fraction"] == -1.0
    assert 0.9 <= out[1]["followed_fraction"] <= 1.0
    assert out[2]["status"] == "ERROR" and "boom" in out[2]["error"]


def test_aggregate_report_and_plots(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(HERE)
    recs = run_trials(trials(), FN, tmp_path, progress=False)
    agg = aggregate(recs)
    assert [a["controller"] for a in agg] == ["lqr", "p"]
    assert agg[0]["trials"] == 3
    assert agg[0]["velocity_norm"] == pytest.approx(0.9)
    assert agg[0]["distance_per_regrasp_norm"] == pytest.approx(0.4 / 0.45)
    assert 0.9 <= agg[0]["followed_fraction"] <= 1.0 and agg[0]["followed_fraction_std"] >= 0
    png = plot_metrics(tmp_path, agg, "demo")
    traj = plot_trajectories(tmp_path, recs, "demo")
    report = write_report(tmp_path, "Demo", agg, argv=["bench", "demo"],
                          images=[png.name, traj.name])
    text = report.read_text()
    assert "Command: `cabletree bench demo`" in text and "| lqr |" in text
    assert f"({os.cpu_count()} CPUs)" in text  # bench timings need the machine's size
    import cv2

    for p in (png, traj):
        img = cv2.imread(str(p))
        assert img is not None and img.std() > 10  # not blank


@pytest.mark.parametrize("groups", [1, 4])
def test_metrics_legend_covers_no_tick_label_nor_bar(groups):
    # a single-group insertion plot could put its legend over the y axis's "1.2"
    import matplotlib.pyplot as plt

    rows = [{"controller": "lqr", "cable": f"c{i}", "speed_m_s": 0.025,
             "followed_fraction": 1.0, "followed_fraction_std": 0.02,
             "distance_per_regrasp_norm": 0.7, "distance_per_regrasp_norm_std": 0.05,
             "velocity_norm": 1.0, "velocity_norm_std": 0.01} for i in range(groups)]
    fig = metrics_figure(rows, "demo")
    try:
        fig.canvas.draw()
        ax = fig.axes[0]
        legend = ax.get_legend().get_window_extent()
        lo, hi = ax.get_ylim()
        labels = [t for t in ax.get_yticklabels()
                  if t.get_visible() and t.get_text() and lo <= t.get_position()[1] <= hi]
        assert len(labels) >= 5
        for t in labels:
            assert not legend.overlaps(t.get_window_extent()), t.get_text()
        for bar in ax.patches:
            assert not legend.overlaps(bar.get_window_extent())
    finally:
        plt.close(fig)


def test_dask_executor_gives_the_same_results(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.syspath_prepend(HERE)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([HERE, os.environ.get("PYTHONPATH", "")]))
    local = run_trials(trials(), FN, tmp_path / "a", jobs=1, progress=False)
    dask = run_trials(trials(), FN, tmp_path / "b", jobs=2, executor="dask", progress=False)
    assert [r["followed_fraction"] for r in local] == [r["followed_fraction"] for r in dask]


def test_report_rows_name_their_fault_case(tmp_path):
    rows = [{"controller": "lqr", "cable": "usb_nylon", "speed_m_s": 0.025, "fault": name,
             "suite": "faults", "trials": 5, "followed_fraction": f,
             "followed_fraction_std": 0.0} for name, f in (("none", 1.0), ("50 ms latency", 0.8))]
    text = write_report(tmp_path, "Faults", rows, argv=["bench", "faults"]).read_text()
    assert "| fault | controller |" in text and "suite" not in text.split("Command")[1]
    assert "| 50 ms latency | lqr | usb_nylon | 0.025 | 5 | 0.800 ± 0.000 |" in text


def test_run_reproduces_a_bench_trial(capsys):
    """README's promise: ``cabletree run`` with a trial's seed and condition replays it (same
    simulation, same metrics), so a lost bench trial can be looked at with ``--log`` and
    ``--record``."""
    from cabletree.bench.trials import run_trial
    from cabletree.cli import main

    seed = 865835247
    condition = {"tree": "follow_cable.yaml", "controller": "lqr", "cable": "usb_nylon",
                 "speed_m_s": 0.025, "faults": {"tactile_drop": 0.1}, "max_time_s": 3.0}
    trial = run_trial(condition, seed)
    assert main(["run", "trees/follow_cable.yaml", "--cable", "usb_nylon", "--seed", str(seed),
                 "--tactile-drop", "0.1", "--max-time", "3", "--json"]) in (0, 1)
    ran = json.loads(capsys.readouterr().out)
    assert ran["ticks"] == trial["ticks"] > 0
    assert ran["followed_fraction"] == trial["followed_fraction"] > 0.0
    assert ran["sim_time_s"] == trial["sim_time_s"]


def test_the_costliest_trials_start_first_and_the_records_keep_their_order(tmp_path,
                                                                           monkeypatch):
    monkeypatch.syspath_prepend(HERE)
    log = tmp_path / "order.txt"

    def trial(name: str, cost: float) -> Trial:
        return Trial("demo", {"name": name, "log": str(log), "speed_m_s": 0.025}, 0,
                     cost=cost)

    ts = [trial("short", 1.0), trial("long", 2.0), trial("short2", 1.0), trial("mid", 1.5)]
    assert ts[0].seed == Trial("demo", ts[0].condition, 0).seed  # the cost is no identity
    out = run_trials(ts, "bench_dummy_trials:logging_trial", tmp_path / "out", jobs=1,
                     progress=False)
    assert log.read_text().split() == ["long", "mid", "short", "short2"]
    assert [r["key"] for r in out] == [t.key for t in ts]


def test_a_trial_shared_by_two_suites_runs_once_and_is_shown_in_both(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(HERE)
    log = tmp_path / "order.txt"
    cond = {"name": "shared", "log": str(log), "speed_m_s": 0.025}
    ts = [Trial("a", dict(cond), 0), Trial("b", dict(cond), 0, seed_suite="a"),
          Trial("b", {**cond, "name": "own"}, 0)]
    assert ts[0].seed == ts[1].seed and ts[0].key == ts[1].key
    assert ts[1].seed != Trial("b", dict(cond), 0).seed  # without a home suite: b's own seed
    out = run_trials(ts, "bench_dummy_trials:logging_trial", tmp_path / "out", jobs=1,
                     progress=False)
    assert log.read_text().split() == ["shared", "own"]
    assert [r["suite"] for r in out] == ["a", "b", "b"]
    assert [r["seed_suite"] for r in out] == ["a", "a", "b"]
    assert out[0]["followed_fraction"] == out[1]["followed_fraction"]
    assert len(list((tmp_path / "out" / "trials").glob("*.json"))) == 2


def test_the_faults_suite_names_each_fault_in_its_plots():
    from cabletree.bench.paper import SUITES

    faults = SUITES["faults"]
    rows = [{"controller": "lqr", "cable": "usb_nylon", "speed_m_s": 0.025, "fault": f}
            for f in ("none", "10% drops", "gripper lag 30 ms")]
    labels = [condition_label(r, faults.by, "\n") for r in rows]
    assert len(set(labels)) == 3 and labels[2].endswith("gripper lag 30 ms"), labels
    # the default keys name only controller, cable and speed: all three would look alike
    assert len({condition_label(r) for r in rows}) == 1
    assert condition_label({"controller": "p", "speed_m_s": None}) == "p"

