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
    assert report["cv_folds"] >= 2
    for name in ("y", "theta", "alpha"):
        assert 0.7 < report["r2_cv_min"][name] <= report["r2_cv_mean"][name] <= 1.0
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
    assert "cross-validation by trajectory" in text


def test_fit_records_the_theta_low_pass_for_the_follower(tmp_path, data_file, capsys):
    out = tmp_path / "m.json"
    assert main(["fit", str(data_file), "--out", str(out), "--theta-lowpass", "0.5",
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["theta_lowpass_s"] == 0.5
    model = CableModel.load(out)
    assert model.theta_lowpass_s == 0.5
    assert model.metadata["commands"][1].endswith("--theta-lowpass 0.5")
    assert main(["fit", str(data_file), "--out", str(out), "--theta-lowpass", "-1"]) == 2
    assert "--theta-lowpass" in capsys.readouterr().err


def test_fit_user_errors_exit_2(tmp_path, capsys):
    assert main(["fit", str(tmp_path / "none.npz"), "--out", str(tmp_path / "m.json")]) == 2
    assert "data file not found" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    np.savez(bad, state=np.zeros((10, 3)), phi=np.zeros(10), dt_s=0.03)
    assert main(["fit", str(bad), "--out", str(tmp_path / "m.json")]) == 2
    assert "trajectory" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["npy", "broken zip", "empty", "text", "directory"])
def test_fit_names_a_file_that_is_not_an_npz_archive(tmp_path, capsys, kind):
    path = tmp_path / "data.npz"
    if kind == "npy":  # np.load would return a bare array for it
        with open(path, "wb") as f:
            np.save(f, np.zeros(3))
    elif kind == "broken zip":
        path.write_bytes(b"PK\x03\x04 not really a zip archive")
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":  # np.load would try it as a pickle
        path.write_text("state,phi\n0,0\n")
    else:
        path.mkdir()
    assert main(["fit", str(path), "--out", str(tmp_path / "m.json")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and str(path) in err
    assert ("directory" if kind == "directory" else "not an .npz archive") in err
    assert not (tmp_path / "m.json").exists()


def test_collect_checks_its_output_before_collecting(tmp_path, capsys, monkeypatch):
    from cabletree.cli import model as control_cli

    def never(*args, **kwargs):
        raise AssertionError("collected although the output cannot be written")

    monkeypatch.setattr(control_cli, "collect", never)
    (tmp_path / "taken.npz").mkdir()
    (tmp_path / "file").write_text("")
    for out, words in ((tmp_path / "taken.npz", "is a directory"),
                       (tmp_path / "taken", "is a directory"),  # collect adds .npz
                       (tmp_path / "file" / "d.npz", "is not a directory")):
        assert main(["collect", "--samples", "60", "--out", str(out)]) == 2
        assert words in capsys.readouterr().err
    assert control_cli._collect_out_path(str(tmp_path / "new" / "d")) == \
        tmp_path / "new" / "d.npz"
    assert (tmp_path / "new").is_dir()  # made for the file, as fit makes the model's


class _Truth:
    def __init__(self, world):
        self.world = world

    def cable_state(self):
        from cabletree.types import CableState

        w = self.world
        return CableState(float(w.cable[0]), float(w.cable[1]), w.alpha())


class _TruthProbe:
    def __init__(self, truth):
        self.truth = truth

    def tick_record(self):
        st = self.truth.cable_state()
        return {"truth": {"y": st.y, "theta": st.theta, "alpha": st.alpha}}


def _fake_backend(spec, seed):
    from test_skills_collect import FakeBackend, World

    class Resettable(FakeBackend):
        def probes(self):
            return (_TruthProbe(self.truth),)

        def reset(self, seed):
            rng = np.random.default_rng(seed)
            fresh = World(rng.uniform(-0.002, 0.002), rng.uniform(-0.2, 0.2))
            self.world.__dict__.update(fresh.__dict__)
            self.truth = _Truth(self.world)

    backend = Resettable(World())
    backend.reset(seed)
    return backend


class _Perception:
    def __init__(self, backend):
        self.backend = backend

    def reset(self):
        pass

    def estimate(self, frame):
        from test_skills_collect import estimator

        return estimator(self.backend.world)(frame)


def test_collect_then_fit_on_a_fake_plant(tmp_path, capsys, monkeypatch):
    from cabletree.cli import model as control_cli

    real_collect = control_cli.collect

    def fake_collect(cable, settings, command, progress, **_):
        return real_collect(cable, settings, command, progress,
                            backend_factory=_fake_backend, perception_factory=_Perception)

    monkeypatch.setattr(control_cli, "collect", fake_collect)
    data = tmp_path / "d.npz"
    assert main(["collect", "--samples", "600", "--seed", "3", "--out", str(data),
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["samples"] == 600 and report["complete"]
    assert report["trajectories"] >= 2
    # The fake's estimates are its truth, so the logged error must vanish.
    assert max(report["estimate_rms_error"].values()) < 1e-9
    loaded = np.load(data)
    assert int(loaded["valid"].sum()) == 600
    assert report["out"] == str(data)
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".")]  # no temporary left
    assert str(loaded["command"]).startswith("cabletree collect --cable usb_nylon")
    # Same seed, same data, bit for bit.
    again = tmp_path / "again.npz"
    assert main(["collect", "--samples", "600", "--seed", "3", "--out", str(again),
                 "--json"]) == 0
    capsys.readouterr()
    np.testing.assert_array_equal(np.load(again)["state"], loaded["state"])
    out = tmp_path / "m.json"
    assert main(["fit", str(data), "--out", str(out), "--json"]) == 0
    fit = json.loads(capsys.readouterr().out)
    assert fit["r2"]["y"] > 0.9 and fit["r2"]["theta"] > 0.9
    assert fit["closed_loop_eigenvalues_real_max"] < 0


def test_collect_refuses_bad_arguments(tmp_path, capsys):
    assert main(["collect", "--samples", "10", "--out", str(tmp_path / "d.npz")]) == 2
    assert "--samples" in capsys.readouterr().err
    assert main(["collect", "--speed", "-1", "--out", str(tmp_path / "d.npz")]) == 2
    assert "--speed" in capsys.readouterr().err
    assert main(["collect", "--noise-hold", "0", "--out", str(tmp_path / "d.npz")]) == 2
    assert "--noise-hold" in capsys.readouterr().err


def test_fit_reports_the_same_fit_on_the_true_state_but_models_the_estimates(tmp_path,
                                                                              capsys):
    x, u, t = synthetic()
    noisy = x + np.random.default_rng(5).normal(0.0, 3.0 * x.std(axis=0), x.shape)
    path = tmp_path / "sim.npz"
    np.savez(path, state=noisy, truth_state=x, phi=u, trajectory=t,
             valid=np.ones(len(x), bool), dt_s=DT, cable="usb_nylon")
    assert main(["fit", str(path), "--out", str(tmp_path / "m.json"), "--json"]) == 0
    with_truth = json.loads(capsys.readouterr().out)
    assert min(with_truth["r2_truth"].values()) > 0.8  # the plant is linear
    assert max(with_truth["r2"].values()) < 0.5  # the estimates are mostly noise
    np.savez(path, state=noisy, phi=u, trajectory=t, valid=np.ones(len(x), bool), dt_s=DT,
             cable="usb_nylon")
    assert main(["fit", str(path), "--out", str(tmp_path / "m2.json"), "--json"]) == 0
    without = json.loads(capsys.readouterr().out)
    assert "r2_truth" not in without
    assert without["K"] == with_truth["K"]  # the truth never reaches the model


def test_collect_runs_with_the_runners_opencv_thread_count_and_restores_it():
    import cv2

    from cabletree.perception.threads import OPENCV_THREADS
    from cabletree.skills.collect import CollectSettings, collect

    seen: set[int] = set()

    class Counting(_Perception):
        def estimate(self, frame):
            seen.add(cv2.getNumThreads())
            return super().estimate(frame)

    before = max(OPENCV_THREADS + 1, cv2.getNumThreads())
    cv2.setNumThreads(before)
    try:
        data = collect("usb_nylon", CollectSettings(samples=50, seed=1),
                       backend_factory=_fake_backend, perception_factory=Counting)
        assert int(np.sum(data["valid"])) == 50
        assert seen == {OPENCV_THREADS}
        assert cv2.getNumThreads() == before
    finally:
        cv2.setNumThreads(before)
