"""tools/branch_trial.py: a run branched where a behaviour starts replays the same state."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TOOL = ROOT / "tools" / "branch_trial.py"
GRIP = "grip next to the fixed gripper"

pytestmark = pytest.mark.skipif(not hasattr(__import__("os"), "fork"), reason="needs fork")


def _branch(tmp_path: Path, at: str, variants: str) -> tuple[subprocess.CompletedProcess,
                                                              list[dict]]:
    out = tmp_path / "v.jsonl"
    proc = subprocess.run(
        [sys.executable, str(TOOL), str(ROOT / "trees" / "follow_cable.yaml"), "--seed", "1",
         "--max-time", "2", "--at", at, "--variants", variants, "--out", str(out)],
        capture_output=True, text=True, timeout=300, cwd=ROOT)
    lines = [json.loads(s) for s in out.read_text().splitlines()] if out.exists() else []
    return proc, lines


def test_branches_replay_the_same_state_and_a_variant_changes_the_run(tmp_path):
    variants = json.dumps([{}, {}, {"params": {GRIP: {"current_ma": 900.0}}, "restart": True}])
    proc, lines = _branch(tmp_path, GRIP, variants)
    assert proc.returncode == 0, proc.stderr
    assert len(lines) == 3

    def fields(rec: dict) -> dict:
        return {k: v for k, v in rec.items() if k not in ("wall_time_s", "cpu_time_s", "variant")}

    plain = [r for r in lines if not r["variant"]]
    changed = [r for r in lines if r["variant"]]
    assert len(plain) == 2 and len(changed) == 1
    assert fields(plain[0]) == fields(plain[1])
    assert fields(changed[0]) != fields(plain[0])
    assert plain[0]["sim_time_s"] == pytest.approx(2.0, abs=0.02)


def test_a_behaviour_that_never_runs_is_an_error(tmp_path):
    proc, lines = _branch(tmp_path, "no such behaviour", "[{}]")
    assert proc.returncode == 2
    assert "never ran" in proc.stderr and not lines


@pytest.mark.parametrize("variants", ["not json", '{"a": 1}', "[1, 2]"])
def test_variants_that_are_not_a_list_of_objects_exit_2(tmp_path, variants):
    proc, lines = _branch(tmp_path, GRIP, variants)
    assert proc.returncode == 2
    assert "--variants" in proc.stderr and not lines
