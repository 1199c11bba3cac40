"""Scripted episodes on the sim for tests and benchmarks: the open-loop follower.

The open-loop follower of the paper's baseline: a constant +x TCP velocity with a fixed grip,
no feedback. It stops when the cable is lost (the moving pads have not touched it for
``lost_after_s``), when the cable's end passes the grip, or at the end of the 0.45 m workspace
(the fixed gripper cannot take the cable back in this version, so there is no regular regrasp).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cabletree.backends.base import Rate

__all__ = ["WORKSPACE_TRAVEL_M", "FollowResult", "open_loop_follow"]

WORKSPACE_TRAVEL_M = 0.45
"""The moving gripper's workspace along the cable (the paper's)."""


@dataclass(frozen=True)
class FollowResult:
    """Outcome of one scripted follow.

    Args:
        followed_fraction: ground-truth followed fraction (DESIGN §11).
        followed_m: arc length that passed through the moving gripper.
        lost: the cable fell out of the grip before the workspace end.
        travel_m: how far the TCP moved along x.
        sim_time_s: sim time of the slide.
        trajectory: ``T x 4`` samples ``(t, y, theta, alpha)`` of the true cable state at
            10 Hz while held.
    """

    followed_fraction: float
    followed_m: float
    lost: bool
    travel_m: float
    sim_time_s: float
    trajectory: np.ndarray


def open_loop_follow(backend, speed_m_s: float = 0.025, travel_m: float = WORKSPACE_TRAVEL_M,
                     lost_after_s: float = 0.2, record: bool = False) -> FollowResult:
    """Slide the moving gripper along +x at constant speed with the grip left as reset set it.

    Args:
        backend: a freshly reset :class:`~cabletree.backends.pybullet.SimBackend`.
        speed_m_s: TCP speed along +x.
        travel_m: distance to slide at most.
        lost_after_s: no pad contact for this long = cable lost.
        record: also sample the true cable state at 10 Hz.

    Returns:
        The outcome.
    """
    arm, clock, truth = backend.arm, backend.clock, backend.truth
    rate = Rate(clock, 125.0)
    x0 = arm.tcp_pose().x
    t0 = clock.now()
    last_touch = t0
    lost = False
    traj = []
    tick = 0
    while arm.tcp_pose().x - x0 < travel_m - 1e-4:
        arm.set_tcp_velocity([speed_m_s, 0, 0, 0, 0, 0], 0.016)
        rate.sleep()
        tick += 1
        if tick % 5 == 0:  # contact checks at 25 Hz are plenty to see a fall
            now = clock.now()
            if truth.held():
                last_touch = now
                if record and tick % 10 == 0:
                    st = truth.cable_state()
                    traj.append((now - t0, st.y, st.theta, st.alpha))
            elif now - last_touch > lost_after_s:
                lost = True
                break
            s, _ = truth.arc_at_moving_gripper()
            if s >= backend.rope.spec.length_m - 1e-3:
                break
    arm.stop()
    truth.sample()
    return FollowResult(truth.followed_fraction(), truth.followed_length_m(), lost,
                        arm.tcp_pose().x - x0, clock.now() - t0,
                        np.asarray(traj, float).reshape(-1, 4))
