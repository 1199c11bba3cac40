"""The perception bench's plug check on real sim follows: every follow is accounted for."""

from __future__ import annotations

import argparse

from cabletree.bench.perception import _sim_follows


def test_sim_follows_account_for_every_run():
    out = _sim_follows(argparse.Namespace(sim_follows=2, sim_follow_length_m=0.3, seed=0))
    assert out["sim_follows"] == 2
    outcomes = (out["sim_plug_felt"] + out["sim_false_plug_detections"] + out["sim_plug_missed"]
                + out["sim_plug_not_reached"])
    assert outcomes == 2
    if out["sim_plug_felt"]:
        assert 0.0 <= out["sim_plug_detect_error_mm"] <= 5.0
