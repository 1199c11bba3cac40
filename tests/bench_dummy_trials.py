"""A cheap, deterministic trial function for testing the experiment runner."""

import numpy as np


def dummy_trial(condition: dict, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    if condition.get("crash"):
        raise RuntimeError("boom")
    speed = condition["speed_m_s"]
    return {"status": "SUCCESS", "followed_fraction": float(rng.uniform(0.9, 1.0)),
            "regrasps": int(rng.integers(1, 4)), "emergency_regrasps": 0,
            "distance_per_regrasp_m": 0.4, "mean_speed_m_s": speed * 0.9,
            "trajectory": [[0.0, 0.0, 0.0], [1.0, 0.1, float(rng.normal(0, 1e-3))]]}


def logging_trial(condition: dict, seed: int) -> dict:
    """``dummy_trial`` that first appends the condition's ``name`` to the file ``log``."""
    with open(condition["log"], "a", encoding="utf-8") as f:
        f.write(condition["name"] + "\n")
    return dummy_trial(condition, seed)


def environment_trial(condition: dict, seed: int) -> dict:
    """``dummy_trial`` plus ``start_env``: the variables named by the condition's ``names``
    as this process's environment held them when it started (Linux: /proc/self/environ),
    which is what a library read on import sees."""
    with open("/proc/self/environ", "rb") as f:
        pairs = [item.split(b"=", 1) for item in f.read().split(b"\0") if b"=" in item]
    start = {k.decode(): v.decode() for k, v in pairs}
    return {**dummy_trial(condition, seed),
            "start_env": {name: start.get(name) for name in condition["names"]}}
