"""``cabletree fit`` on a data file (synthetic data from a known model)."""

import json

import numpy as np
import pytest
from test_control_model import DT, synthetic

from cabletree.cli import main
from cabletree.control.model import CableModel


@pytest.fixture
def data_file(tmp_path):
    x, u, t = synthetic()
    path = tmp_path / "data.npz"
    np.savez(path, state=x, phi=u, trajectory=t, valid=np.ones(len(x), bool), dt_s=DT,
             speed_m_s=0.025, seed=0, cable="usb_nylon",
             command="cabletree collect --cable usb_nylon --samples 2100 --seed 0 --out data.npz")
    return path


def test_fit_writes_a_stable_model_and_reports_json(tmp_path, data_file, capsys):
    out = tmp_path / "model.json"
    assert main(["fit", str(data_file), "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["r2"]) == {"y", "theta", "alpha"}
    assert min(report["r2"].values()) > 0.8
    assert report["closed_loop_eigenvalues_real_max"] < 0
    model = CableModel.load(out)
    assert model.cable == "usb_nylon"
    assert model.is_stable()
    commands = model.metadata["commands"]
    assert commands[0].startswith("cabletree collect --cable usb_nylon")
    assert commands[1].startswith("cabletree fit ") and "--out" in commands[1]
    np.testing.assert_allclose(model.K, report["K"])


def test_fit_prints_a_summary(tmp_path, data_file, capsys):
    assert main(["fit", str(data_file), "--out", str(tmp_path / "m.json")]) == 0
    text = capsys.readouterr().out
    assert "validation R^2" in text and "stable" in text


def test_fit_user_errors_exit_2(tmp_path, capsys):
    assert main(["fit", str(tmp_path / "none.npz"), "--out", str(tmp_path / "m.json")]) == 2
    assert "data file not found" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    np.savez(bad, state=np.zeros((10, 3)), phi=np.zeros(10), dt_s=0.03)
    assert main(["fit", str(bad), "--out", str(tmp_path / "m.json")]) == 2
    assert "trajectory" in capsys.readouterr().err
