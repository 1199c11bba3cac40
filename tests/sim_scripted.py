"""Scripted episodes on the sim for tests: the open-loop follower, with ground truth.

The open-loop follower of the paper's baseline: a constant +x TCP velocity with a fixed grip,
no feedback, and (optionally) a regular regrasp at the end of the 0.45 m workspace: the cable
is fed to the fixed gripper and the slide starts again beside it. It stops when the cable is
lost (the moving pads have not touched it for ``lost_after_s``) or when the cable's end
reaches the grip. The regrasp here is scripted with ground truth only for its checks; the
tree behaviours do their own from tactile data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cabletree.backends.base import Rate

__all__ = ["WORKSPACE_TRAVEL_M", "FollowResult", "open_loop_follow"]

WORKSPACE_TRAVEL_M = 0.45
"""The moving gripper's workspace along the cable (the paper's)."""
FEED_TCP_X_M = 0.025
"""Where the moving TCP brings the cable for the fixed gripper to take it (x, m)."""


@dataclass(frozen=True)
class FollowResult:
    """Outcome of one scripted follow.

    Args:
        followed_fraction: ground-truth followed fraction.
        followed_m: arc length that passed through the moving gripper.
        lost: the cable fell out of the grip.
        travel_m: how far the TCP moved along x, summed over the slides.
        regrasps: regular regrasps made.
        sim_time_s: sim time of the slide.
        trajectory: ``T x 4`` samples ``(t, y, theta, alpha)`` of the true cable state at
            10 Hz while held.
    """

    followed_fraction: float
    followed_m: float
    lost: bool
    travel_m: float
    regrasps: int
    sim_time_s: float
    trajectory: np.ndarray


def regrasp(backend, squeeze_n: float = 3.0, settle_s: float = 0.3) -> bool:
    """Feed the cable to the fixed gripper and grasp again beside it (a regular regrasp).

    Args:
        backend: the sim backend, its moving gripper holding the cable.
        squeeze_n: grip force per pad while carrying the cable back.
        settle_s: wait after each gripper move.

    Returns:
        Whether both grippers hold the cable afterwards.
    """
    arm, clock, moving, fixed = (backend.arm, backend.clock, backend.moving_gripper,
                                 backend.fixed_gripper)
    d = backend.cable.diameter_m
    k = backend.servo_options.stiffness_n_per_m
    hold_width = moving.last_target_m
    arm.stop()
    clock.sleep(0.1)
    moving.command_width(d - 2.0 * squeeze_n / k)
    clock.sleep(settle_s)
    fixed.open()
    clock.sleep(settle_s)
    pose = arm.tcp_pose()
    # pads edge to edge: the cable leaving the moving pads then lies in the fixed jaws
    arm.move_to(type(pose)(FEED_TCP_X_M, pose.y, pose.z, pose.rx, pose.ry, pose.rz),
                speed_m_s=0.1)
    fixed.close()
    clock.sleep(settle_s)
    moving.command_width(d + 0.006)
    clock.sleep(settle_s)
    moving.command_width(hold_width)
    clock.sleep(settle_s)
    return bool(backend.fixed_body.holding() and backend.truth.held())


def open_loop_follow(backend, speed_m_s: float = 0.025, travel_m: float = WORKSPACE_TRAVEL_M,
                     regrasps: bool = False, lost_after_s: float = 0.2,
                     record: bool = False) -> FollowResult:
    """Slide the moving gripper along +x at constant speed with the grip left as reset set it.

    Args:
        backend: a freshly reset :class:`~cabletree.backends.pybullet.SimBackend`.
        speed_m_s: TCP speed along +x.
        travel_m: length of one slide (the workspace).
        regrasps: regrasp at the end of each slide and go on until the cable is lost or ends.
        lost_after_s: no pad contact for this long = cable lost.
        record: also sample the true cable state at 10 Hz.

    Returns:
        The outcome.
    """
    arm, clock, truth = backend.arm, backend.clock, backend.truth
    # the last capsule is a rigid stick: once its node passes the pad the cable has ended
    end_m = backend.rope.spec.length_m - backend.rope.segment_m
    t0 = clock.now()
    lost = False
    traj: list[tuple[float, float, float, float]] = []
    total_travel = 0.0
    n_regrasps = 0
    while True:
        lost, at_end, travel = _slide(backend, speed_m_s, travel_m, lost_after_s, end_m,
                                      traj if record else None, t0)
        total_travel += travel
        if lost or at_end or not regrasps:
            break
        n_regrasps += 1
        if not regrasp(backend):
            lost = True
            break
    arm.stop()
    truth.sample()
    return FollowResult(truth.followed_fraction(), truth.followed_length_m(), lost,
                        total_travel, n_regrasps, clock.now() - t0,
                        np.asarray(traj, float).reshape(-1, 4))


def _slide(backend, speed_m_s, travel_m, lost_after_s, end_m, traj, t0):
    arm, clock, truth = backend.arm, backend.clock, backend.truth
    rate = Rate(clock, 125.0)
    x0 = arm.tcp_pose().x
    last_touch = clock.now()
    tick = 0
    while arm.tcp_pose().x - x0 < travel_m - 1e-4:
        arm.set_tcp_velocity([speed_m_s, 0, 0, 0, 0, 0], 0.016)
        rate.sleep()
        tick += 1
        if tick % 5 == 0:  # contact checks at 25 Hz are plenty to see a fall
            now = clock.now()
            if truth.held():
                last_touch = now
                if traj is not None and tick % 10 == 0:
                    st = truth.cable_state()
                    traj.append((now - t0, st.y, st.theta, st.alpha))
            elif now - last_touch > lost_after_s:
                return True, False, arm.tcp_pose().x - x0
            if truth.arc_at_moving_gripper()[0] >= end_m:
                return False, True, arm.tcp_pose().x - x0
    arm.stop()
    return False, False, arm.tcp_pose().x - x0
