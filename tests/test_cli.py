"""The command line: help, version, and user errors as exit 2 without a traceback."""

from __future__ import annotations

import json
import subprocess
import sys

from cabletree import __version__
from cabletree.cli import main


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cabletree.cli", *args], capture_output=True,
                          text=True, timeout=120, stdin=subprocess.DEVNULL)


def test_help_lists_commands():
    out = run_cli("--help")
    assert out.returncode == 0
    assert "commands:" in out.stdout and "cables" in out.stdout


def test_version(capsys):
    out = run_cli("--version")
    assert out.returncode == 0 and __version__ in out.stdout


def test_user_error_exits_2_with_one_clear_line(tmp_path):
    bad = tmp_path / "cable.yaml"
    bad.write_text("length_m: 1\ndiameter_m: -1\n")
    out = run_cli("cables", str(bad))
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert f"{bad}:2:" in out.stderr and "diameter_m" in out.stderr


def test_cables_json(capsys):
    assert main(["cables", "--json", "headphone"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["cables"][0]["name"] == "headphone"
    assert data["cables"][0]["plug"]["diameter_m"] == 0.0035


def test_unknown_command_is_a_usage_error():
    out = run_cli("no-such-command")
    assert out.returncode == 2 and "Traceback" not in out.stderr
