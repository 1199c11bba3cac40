"""Fitting x_dot = A x + B u, LQR design and the model file."""

import json

import numpy as np
import pytest
from scipy.linalg import expm

from cabletree.control.model import (
    CableModel,
    cross_validate,
    design_lqr,
    fit_linear_model,
)
from cabletree.errors import ConfigError

# A plausible cable-gripper model: y and theta coupled, alpha slow and open-loop unstable.
A_TRUE = np.array([[-0.4, 0.010, 0.0],
                   [-6.0, -0.9, 0.5],
                   [0.5, 0.0, 0.08]])
B_TRUE = np.array([[0.012], [0.6], [0.06]])
DT = 1.0 / 30.0


def synthetic(n_traj=6, n_per=350, noise=(2e-5, 2e-3, 2e-4), seed=1, sub=4):
    """Trajectories of the true model under a noisy P-like law, with estimate noise.

    Like ``cabletree collect``: the law runs ``sub`` times per logged sample (the arm rate is
    above the tactile rate) and the logged phi is the mean input over the sample interval.
    """
    rng = np.random.default_rng(seed)
    h = DT / sub
    # Exact zero-order-hold discretisation of the true model over one control period.
    m = expm(np.block([[A_TRUE, B_TRUE], [np.zeros((1, 4))]]) * h)
    ad, bd = m[:3, :3], m[:3, 3:]
    xs, us, ts = [], [], []
    for t in range(n_traj):
        x = rng.uniform([-0.004, -0.3, -0.1], [0.004, 0.3, 0.1])
        for _ in range(n_per):
            xs.append(x + rng.normal(0.0, noise))
            ts.append(t)
            applied = []
            for _ in range(sub):
                u = float(np.clip(-20.0 * x[0] - 0.5 * x[1] - 2.0 * x[2]
                                  + rng.uniform(-0.4, 0.4), -1.0, 1.0))
                applied.append(u)
                x = ad @ x + bd[:, 0] * u
            us.append(float(np.mean(applied)))
    return np.array(xs), np.array(us), np.array(ts)


@pytest.fixture(scope="module")
def fit():
    x, u, t = synthetic()
    return fit_linear_model(x, u, t, DT, seed=0)


def test_fit_recovers_the_true_model(fit):
    np.testing.assert_allclose(fit.A, A_TRUE, atol=0.08 * np.abs(A_TRUE).max())
    np.testing.assert_allclose(fit.B, B_TRUE, rtol=0.1, atol=1e-3)
    for name in ("y", "theta", "alpha"):
        assert fit.r2[name] > 0.8, (name, fit.r2)


def test_split_by_trajectory_is_disjoint_and_about_20_percent(fit):
    assert not set(fit.train_trajectories) & set(fit.val_trajectories)
    assert 0.1 < fit.n_val / (fit.n_train + fit.n_val) < 0.3
    assert fit.split == "trajectory"


def test_cross_validation_holds_out_every_trajectory_once():
    x, u, t = synthetic(n_traj=7, n_per=200)
    cv = cross_validate(x, u, t, DT, folds=5, seed=3)
    assert cv["folds"] == 5 and len(cv["r2_per_fold"]) == 5
    for name in ("y", "theta", "alpha"):
        assert cv["r2_min"][name] > 0.8, (name, cv)
        assert cv["r2_min"][name] <= cv["r2_mean"][name]
    # more folds than trajectories: one trajectory per fold
    assert cross_validate(x, u, t, DT, folds=20)["folds"] == 7


def test_cross_validation_exposes_a_trajectory_the_model_does_not_fit():
    x, u, t = synthetic(n_traj=6, n_per=250)
    odd = t == 2
    x = x.copy()
    x[odd, 1] += 0.02 * np.sin(np.arange(odd.sum()) * 1.5)  # theta shaken on one trajectory
    cv = cross_validate(x, u, t, DT, folds=6)
    per = [f["theta"] for f in cv["r2_per_fold"]]
    assert cv["r2_min"]["theta"] == min(per) < 0.5
    assert sorted(per)[1] > 0.7  # the other folds still fit


def test_cross_validation_rejects_bad_arguments():
    x, u, t = synthetic(n_traj=3, n_per=120)
    with pytest.raises(ConfigError, match="folds >= 2"):
        cross_validate(x, u, t, DT, folds=1)
    with pytest.raises(ConfigError, match="at least 2 trajectories"):
        cross_validate(x, u, np.zeros_like(t), DT)
    with pytest.raises(ConfigError, match="must leave both sets"):
        fit_linear_model(x, u, t, DT, val_trajectories=[0, 1, 2])


def test_block_split_and_central_differences_also_work():
    x, u, t = synthetic(n_traj=2, noise=(0.0, 0.0, 0.0))
    res = fit_linear_model(x, u, t, DT, split="block", derivative="central")
    # Noise-free data: central differences are accurate to O(dt^2).
    np.testing.assert_allclose(res.A, A_TRUE, atol=0.05 * np.abs(A_TRUE).max())
    assert min(res.r2.values()) > 0.95


def test_noise_without_smoothing_hurts_the_fit():
    # The reason for the Savitzky-Golay default: raw differences of noisy estimates.
    x, u, t = synthetic(noise=(1e-4, 1e-2, 1e-3))
    smooth = fit_linear_model(x, u, t, DT)
    raw = fit_linear_model(x, u, t, DT, derivative="central")
    assert smooth.r2["theta"] > raw.r2["theta"]


def test_invalid_samples_split_runs_instead_of_being_differentiated():
    x, u, t = synthetic(n_traj=3, noise=(0.0, 0.0, 0.0))
    valid = np.ones(len(x), bool)
    valid[100:110] = False
    x = x.copy()
    x[100:110] = 1e3  # garbage where the estimate was invalid
    res = fit_linear_model(x, u, t, DT, valid=valid, split="block")
    assert min(res.r2.values()) > 0.95


def test_lqr_stabilises_the_fitted_model(fit):
    assert np.max(np.linalg.eigvals(A_TRUE).real) > 0  # the open loop is unstable
    K, eig = design_lqr(fit.A, fit.B)
    assert K.shape == (1, 3)
    closed = np.linalg.eigvals(fit.A - fit.B @ K)
    assert np.all(closed.real < 0)
    np.testing.assert_allclose(np.sort_complex(closed), np.sort_complex(eig), atol=1e-8)
    # ... and, being a fit close to the truth, the true plant too.
    assert np.all(np.linalg.eigvals(A_TRUE - B_TRUE @ K).real < 0)


def test_lqr_refuses_an_unstabilisable_model():
    with pytest.raises(ConfigError, match="stabilisable"):
        design_lqr(np.eye(3), np.zeros((3, 1)))


def test_too_little_data_is_a_user_error():
    x, u, t = synthetic(n_traj=1, n_per=30)
    with pytest.raises(ConfigError, match="2 trajectories"):
        fit_linear_model(x, u, t, DT)


def model(fit):
    K, _ = design_lqr(fit.A, fit.B)
    return CableModel(A=fit.A, B=fit.B, K=K, Q=np.diag([1.0, 1.0, 0.1]), R=np.array([[0.1]]),
                      dt_s=DT, cable="usb_nylon",
                      metadata={"commands": ["cabletree fit data.npz --out m.json"],
                                "r2": fit.r2})


def test_model_file_round_trips(tmp_path, fit):
    m = model(fit)
    path = tmp_path / "m.json"
    m.save(path)
    back = CableModel.load(path)
    for name in ("A", "B", "K", "Q", "R"):
        np.testing.assert_array_equal(getattr(back, name), getattr(m, name))
    assert back.dt_s == DT and back.cable == "usb_nylon"
    assert back.metadata["commands"] == ["cabletree fit data.npz --out m.json"]
    assert back.is_stable()


def test_saving_a_model_creates_its_directory_and_leaves_no_temporary_file(tmp_path, fit):
    path = tmp_path / "models" / "new" / "m.json"
    model(fit).save(path)
    assert CableModel.load(path).cable == "usb_nylon"
    assert [p.name for p in path.parent.iterdir()] == ["m.json"]


def test_bad_model_files_name_the_problem(tmp_path, fit):
    path = tmp_path / "m.json"
    with pytest.raises(ConfigError, match="not found"):
        CableModel.load(path)
    path.write_text("{ nope")
    with pytest.raises(ConfigError, match=r"m\.json:1:3: not valid JSON"):
        CableModel.load(path)
    data = model(fit).to_dict()
    data["K"] = [[1.0, 2.0]]
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=r"field 'K'.*1x3"):
        CableModel.load(path)


def test_the_shipped_default_model_is_a_stable_usb_nylon_model_with_its_provenance():
    from cabletree.control.model import default_model_path, load_default_model

    model = load_default_model()
    assert model.cable == "usb_nylon"
    assert model.is_stable()
    np.testing.assert_allclose(np.diag(model.Q), [1.0, 1.0, 0.1])
    np.testing.assert_allclose(model.R, [[0.1]])
    # K is the LQR gain of the stored (A, B): recompute it.
    K, _ = design_lqr(model.A, model.B, model.Q, model.R)
    np.testing.assert_allclose(model.K, K, rtol=1e-6)
    collect_cmd, fit_cmd = model.metadata["commands"]
    assert collect_cmd.startswith("cabletree collect --cable usb_nylon --samples 2000 --seed 0")
    assert fit_cmd.startswith("cabletree fit ") and "model_usb_nylon.json" in fit_cmd
    assert set(model.metadata["r2"]) == {"y", "theta", "alpha"}
    assert default_model_path().name == "model_usb_nylon.json"


def test_cabletree_model_selects_another_model_file(tmp_path, fit, monkeypatch):
    from cabletree.control.model import load_default_model

    path = tmp_path / "mine.json"
    model(fit).save(path)
    monkeypatch.setenv("CABLETREE_MODEL", str(path))
    np.testing.assert_array_equal(load_default_model().K, model(fit).K)
    monkeypatch.setenv("CABLETREE_MODEL", str(tmp_path / "missing.json"))
    with pytest.raises(ConfigError, match=r"missing\.json"):
        load_default_model()


def test_the_theta_low_pass_round_trips_and_files_without_it_get_none(tmp_path, fit):
    m = model(fit)
    m.theta_lowpass_s = 0.5
    path = tmp_path / "m.json"
    m.save(path)
    assert CableModel.load(path).theta_lowpass_s == 0.5
    data = json.loads(path.read_text())
    del data["theta_lowpass_s"]  # a file written before the field existed
    path.write_text(json.dumps(data))
    assert CableModel.load(path).theta_lowpass_s == 0.0
    for bad in (-1.0, True, "0.5"):
        data["theta_lowpass_s"] = bad
        path.write_text(json.dumps(data))
        with pytest.raises(ConfigError, match=r"field 'theta_lowpass_s'.*>= 0"):
            CableModel.load(path)


@pytest.mark.parametrize("name, window, lowpass", [("model_usb_nylon.json", 9, 0.0),
                                                   ("model_usb_nylon_excited.json", 31, 0.5)])
def test_each_shipped_model_is_what_fit_makes_of_its_shipped_data(name, window, lowpass):
    """The packaged models are the output of their recorded commands: refitting the packaged
    data gives the same matrices and metrics."""
    import hashlib
    import shlex

    from cabletree.control.identification import fit_data_file
    from cabletree.control.model import default_model_path

    data_dir = default_model_path().parent
    shipped = CableModel.load(data_dir / name)
    fit_cmd = shlex.split(shipped.metadata["commands"][1])
    data_path = data_dir / shipped.metadata["data_file"]
    assert fit_cmd[:2] == ["cabletree", "fit"] and fit_cmd[2].endswith(data_path.name)
    assert fit_cmd[fit_cmd.index("--window") + 1] == str(window)
    assert hashlib.sha256(data_path.read_bytes()).hexdigest() == shipped.metadata["data_sha256"]
    refit, report = fit_data_file(data_path, window=window, theta_lowpass_s=lowpass)
    for matrix in ("A", "B", "K"):
        np.testing.assert_allclose(getattr(refit, matrix), getattr(shipped, matrix), rtol=1e-9,
                                   atol=1e-12)
    assert shipped.theta_lowpass_s == lowpass and shipped.is_stable()
    for state in ("y", "theta", "alpha"):
        assert report["r2"][state] == pytest.approx(shipped.metadata["r2"][state], abs=1e-12)


def test_the_excited_model_meets_the_fit_bar_on_its_split():
    """The bar on the fit: validation R^2 >= 0.7 for y and theta, a stable closed loop (the
    follow half of the bar is measured with ``cabletree run``, README)."""
    from cabletree.control.model import default_model_path

    model = CableModel.load(default_model_path().parent / "model_usb_nylon_excited.json")
    assert model.metadata["r2"]["y"] >= 0.7 and model.metadata["r2"]["theta"] >= 0.7
    assert model.metadata["closed_loop_eigenvalues_real_max"] < 0
