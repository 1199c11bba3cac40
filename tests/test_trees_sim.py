"""A task composed from YAML alone, run against the PyBullet sim (and the kinematic backend)."""

from __future__ import annotations

import numpy as np
import py_trees
import pytest

from cabletree.runlog import RunLog, read_log
from cabletree.runner import run_tree
from cabletree.skills.context import RobotContext, RunConfig

MAIN = """
cabletree: 1
import: [lib/approach.yaml]
main: task
trees:
  task:
    sequence:
      name: grasp, approach with retries, release
      memory: true
      children:
        - behaviour: GraspCable
          params: {gripper: moving, current_ma: 300.0}
        - retry:
            name: retry the approach
            num_failures: 5
            child:
              subtree: approach
              name: approach_jack
              ports: {target: "{jack}"}
        - behaviour: OpenGripper
          params: {gripper: moving}
"""

LIB = {"lib/approach.yaml": """
cabletree: 1
trees:
  approach:
    doc: one time-limited attempt to get over the jack
    ports:
      target: out
    root:
      timeout:
        duration_s: 1.0
        child:
          behaviour: MoveToJack
          params: {offset_m: [0.0, 0.0, 0.05], speed_m_s: 0.1}
          ports: {jack_pose: "{target}"}
"""}


def _failures_of_retry(root: py_trees.behaviour.Behaviour) -> int:
    retry = next(n for n in root.iterate() if isinstance(n, py_trees.decorators.Retry))
    return retry.failures


def _check_composed_run(root, context):
    backend = context.backend
    result = run_tree(root, context, max_time_s=60.0, tree_name="task")
    assert result.status == "success", result.error
    jack = backend.landmarks()["jack"]
    assert np.linalg.norm(backend.arm.tcp_pose().position - jack.position
                          - np.array([0, 0, 0.05])) < 2e-3
    # 0.32 m at 0.1 m/s with 1 s attempts: the timeout fired (on the backend clock) and the
    # retry carried the move on from where it stopped.
    assert _failures_of_retry(root) >= 2
    assert py_trees.blackboard.Blackboard.get("/jack") == jack  # only the declared port crossed
    assert not py_trees.blackboard.Blackboard.exists("/approach_jack/target")
    return result


def test_yaml_composed_task_on_the_kinematic_backend(load_tree, kinematic_context):
    root = load_tree(MAIN, context=kinematic_context, files=LIB)
    _check_composed_run(root, kinematic_context)
    assert _failures_of_retry(root) == 3  # 3.2 s of travel in 1 s attempts


def test_yaml_composed_task_on_the_sim(load_tree, sim_context):
    root = load_tree(MAIN, context=sim_context, files=LIB)
    result = _check_composed_run(root, sim_context)
    assert result.followed_fraction is not None  # the sim's truth reached the summary
    assert result.inserted is False  # the plug was never near the bore
    assert sim_context.backend.moving_gripper.width() > 0.09  # released


def _logged_sim_run(load_tree, tree: str, spec, seed: int, log_dir, max_time_s: float):
    """Run ``tree`` on the sim with a run log in ``log_dir`` (skip without the sim); the log
    read back, and the plug's true state at the end (None without a plug)."""
    from cabletree.backends.factory import open_backend
    from cabletree.errors import BackendError

    try:
        backend = open_backend("sim", cable=spec, seed=seed)
    except BackendError as exc:
        pytest.skip(f"sim backend not available: {exc}")
    with backend:
        context = RobotContext(backend, RunConfig(cable=spec, seed=seed))
        root = load_tree(tree, context=context)
        with RunLog(log_dir) as log:
            result = run_tree(root, context, max_time_s=max_time_s, log=log)
        assert result.status == "success", result.error
        plug = backend.truth.plug_state() if spec.plug else None
    return read_log(log_dir), plug


def test_sim_runs_are_bit_identical_for_a_seed(load_tree, cabletree_cable, tmp_path):
    tree = """
    cabletree: 1
    trees:
      t:
        sequence:
          memory: true
          children:
            - {behaviour: GraspCable, params: {gripper: moving}}
            - {behaviour: MoveToJack, params: {offset_m: [0.0, 0.0, 0.1], speed_m_s: 0.2}}
    """
    logs = [_logged_sim_run(load_tree, tree, cabletree_cable, 5, tmp_path / f"run{run}", 20.0)[0]
            for run in range(2)]
    a, b = (np.array([r["tcp"] + [r["moving_width_m"]] for r in lg.ticks]) for lg in logs)
    assert a.shape == b.shape and a.shape[0] > 100
    assert np.array_equal(a, b)


def test_a_sim_tick_log_carries_the_plugs_true_pose_for_a_cable_with_a_plug(load_tree,
                                                                          cabletree_cable,
                                                                          tmp_path):
    """Each tick's truth record holds the plug's depth in the jack, its offset from the bore's
    axis and its tilt when the cable has a plug, and no plug record when it has none."""
    from cabletree.cables import load_cable

    tree = """
    cabletree: 1
    trees:
      t: {behaviour: Wait, params: {duration_s: 0.1}}
    """
    for spec in (load_cable("headphone"), cabletree_cable):
        log, truth = _logged_sim_run(load_tree, tree, spec, 1, tmp_path / spec.name, 5.0)
        ticks = log.ticks
        assert ticks
        if spec.plug is None:
            assert all("plug" not in t["truth"] for t in ticks)
            continue
        last = ticks[-1]["truth"]["plug"]
        assert set(last) == {"depth_m", "radial_offset_m", "tilt_rad"}
        # the plug dangles at the cable's end, far to the side of the jack
        assert last["radial_offset_m"] > 0.05
        assert last["depth_m"] == pytest.approx(truth.depth_m, abs=0.005)
        assert last["radial_offset_m"] == pytest.approx(truth.radial_offset_m, abs=0.005)
