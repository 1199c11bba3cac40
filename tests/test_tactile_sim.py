"""Simulated GelSight images (cabletree/backends/pybullet/tactile.py); no PyBullet needed.

The image measures here are deliberately simple (moments of |image - reference|, thresholded
dark blobs) and independent of cabletree.perception.
"""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np
import pytest

from cabletree.backends.base import Clock
from cabletree.backends.pybullet.tactile import GelModel, GelSightRenderer, SimTactileSensor
from cabletree.types import BallPress, PadContact, SensorGeometry

GEOM = SensorGeometry()
CABLE_R = 0.00175  # a 3.5 mm USB cable


def cable(y=0.0, theta=0.0, force=1.0, friction=(0.0, 0.0), radius=CABLE_R, n=41,
          length=0.04) -> PadContact:
    """A straight cable through the pad point (0, y) at angle theta."""
    s = np.linspace(-length / 2, length / 2, n)
    pts = np.stack([s * np.cos(theta), y + s * np.sin(theta)], axis=1)
    return PadContact(pts, np.full(n, radius), force, friction, True)


def diff_weight(img: np.ndarray, ref: np.ndarray, thr: float = 25.0) -> np.ndarray:
    """|img - ref| summed over channels, box-filtered against noise, above a threshold."""
    d = np.abs(img.astype(np.int16) - ref.astype(np.int16)).sum(axis=2).astype(np.float32)
    return np.maximum(cv2.blur(d, (7, 7)) - thr, 0.0)


def imprint_moments(w: np.ndarray) -> tuple[float, float, float, float]:
    """Centroid (u, v), principal angle and the spread across the principal axis, pixels."""
    v, u = np.mgrid[0:w.shape[0], 0:w.shape[1]]
    m = w.sum()
    assert m > 0, "no imprint"
    uc, vc = (w * u).sum() / m, (w * v).sum() / m
    mu20 = (w * (u - uc) ** 2).sum() / m
    mu02 = (w * (v - vc) ** 2).sum() / m
    mu11 = (w * (u - uc) * (v - vc)).sum() / m
    theta = 0.5 * math.atan2(2 * mu11, mu20 - mu02)
    lam_min = 0.5 * (mu20 + mu02) - math.hypot(0.5 * (mu20 - mu02), mu11)
    return uc, vc, theta, math.sqrt(max(lam_min, 0.0))


def dark_blobs(img: np.ndarray, thr: int = 70, min_area: int = 12) -> np.ndarray:
    """Centroids (u, v) of dark blobs: a threshold and connected components."""
    grey = img.mean(axis=2).astype(np.uint8)
    _n, _, stats, cents = cv2.connectedComponentsWithStats((grey < thr).astype(np.uint8))
    keep = stats[1:, cv2.CC_STAT_AREA] >= min_area
    return cents[1:][keep]


def mean_shift(before: np.ndarray, after: np.ndarray, max_px: float) -> np.ndarray:
    """Mean displacement of blobs matched by nearest neighbour within ``max_px``."""
    d = np.linalg.norm(after[:, None, :] - before[None, :, :], axis=2)
    j = np.argmin(d, axis=1)
    ok = d[np.arange(len(after)), j] < max_px
    assert ok.sum() >= 20, "too few markers matched"
    return (after[ok] - before[j[ok]]).mean(axis=0)


@pytest.fixture(scope="module")
def renderer() -> GelSightRenderer:
    return GelSightRenderer(seed=3)


@pytest.fixture(scope="module")
def plain() -> GelSightRenderer:
    """No markers: the imprint alone."""
    return GelSightRenderer(markers=(0, 0), seed=3)


# ----------------------------------------------------------------------------- no contact


def test_no_contact_equals_reference_up_to_noise(renderer):
    ref = renderer.reference()
    assert ref.dtype == np.uint8 and ref.shape == (240, 320, 3)
    a = renderer.render(PadContact(), frame_index=1).astype(float)
    b = renderer.render(PadContact(), frame_index=2).astype(float)
    assert not np.array_equal(a, b)  # the noise differs from frame to frame
    for img in (a, b):
        d = img - ref
        assert abs(d.mean()) < 0.5
        # sigma 7 in the frame, sigma 7 / sqrt(8) in the 8-frame reference, quantisation
        assert 6.5 < d.std() < 8.5
        assert np.abs(d).max() < 60


def test_no_contact_is_exactly_reference_without_noise():
    r = GelSightRenderer(noise_sigma=0.0)
    assert np.array_equal(r.render(PadContact()), r.reference())
    # geometry with in_contact False, or without force, leaves the gel flat
    idle = PadContact(cable().centreline_m, cable().radius_m, 1.0, (0.5, 0.0), False)
    assert np.array_equal(r.render(idle), r.reference())
    assert np.array_equal(r.render(cable(force=0.0)), r.reference())
    assert not np.array_equal(r.render(cable()), r.reference())


# ----------------------------------------------------------------------------- imprint pose

POSES = [(-0.003, -45.0), (-0.003, 0.0), (-0.003, 30.0), (0.0, -20.0), (0.0, 0.0),
         (0.0, 45.0), (0.0025, -45.0), (0.0025, 20.0), (0.0025, 45.0)]


@pytest.mark.parametrize("force", [0.5, 2.0])
@pytest.mark.parametrize(("y", "theta_deg"), POSES)
def test_imprint_centre_and_direction_match_truth(plain, y, theta_deg, force):
    contact = cable(y, math.radians(theta_deg), force)
    w = diff_weight(plain.render(contact, frame_index=5), plain.reference())
    uc, vc, theta, _ = imprint_moments(w)
    # the imprint's axis, evaluated at the pad centre column, against the true y at x = 0
    v_mid = vc + math.tan(theta) * ((GEOM.width_px - 1) / 2 - uc)
    _, y_img = GEOM.to_metres(0.0, v_mid)
    half_width = math.sqrt(2 * CABLE_R * plain.contact_depth_m(contact)[0])
    # |dI| is not symmetric across the cable (the three lights are not), so the centroid may
    # sit up to a third of the contact half-width off the axis; measured <= 0.25 a
    assert abs((y_img - y) * math.cos(theta)) < 0.35 * half_width
    # measured <= 1 deg; the visible segment of the imprint is long, so the axis is sharp
    assert abs(math.degrees(theta) - theta_deg) < 1.5


def test_imprint_follows_y_monotonically(plain):
    rows = []
    for y in np.linspace(-0.004, 0.004, 5):
        _, vc, _, _ = imprint_moments(diff_weight(plain.render(cable(y), 9), plain.reference()))
        rows.append(vc)
    assert np.all(np.diff(rows) > 0.8 * 0.002 / GEOM.m_per_px)  # 2 mm steps, in rows


def test_harder_press_gives_deeper_wider_imprint(plain):
    depths = [plain.contact_depth_m(cable(force=f))[0] for f in (0.25, 0.5, 1.0, 2.0, 4.0)]
    assert np.all(np.diff(depths) > 0)
    widths = [imprint_moments(diff_weight(plain.render(cable(force=f), 4), plain.reference()))[3]
              for f in (0.25, 1.0, 4.0)]
    assert widths[0] < widths[1] < widths[2]


def test_contact_depth_carries_the_normal_force():
    # Winkler line load q = (4/3) k sqrt(2 r) d^1.5 over the cable length on the pad
    gel = GelModel()
    r = GelSightRenderer(markers=(0, 0), gel=gel)
    for force in (0.3, 1.0, 3.0):
        d = r.contact_depth_m(cable(force=force))[0]
        on_pad = GEOM.size_m[0]
        q = (4 / 3) * gel.foundation_stiffness_pa_per_m * math.sqrt(2 * CABLE_R) * d ** 1.5
        assert q * on_pad == pytest.approx(force, rel=0.03)


def test_plug_gives_wider_imprint_and_lifts_the_thin_cable(plain):
    ref = plain.reference()
    thin = cable(radius=0.0011, force=1.0)
    plug = cable(radius=0.003, force=1.0)
    w_thin = imprint_moments(diff_weight(plain.render(thin, 1), ref))[3]
    w_plug = imprint_moments(diff_weight(plain.render(plug, 1), ref))[3]
    assert w_plug > 1.2 * w_thin
    # a cable ending in a plug in the right half of the pad: the plug takes the load
    s = np.linspace(-0.02, 0.02, 81)
    radius = np.where(s > 0.002, 0.003, 0.0011)
    mixed = PadContact(np.stack([s, np.zeros_like(s)], 1), radius, 1.0, (0.0, 0.0), True)
    depth = plain.contact_depth_m(mixed)
    assert np.all(depth[s < 0] == 0) and np.all(depth[s > 0.003] > 0)
    w = diff_weight(plain.render(mixed, 1), ref)
    centre = GEOM.width_px // 2
    assert w[:, centre + 40:].sum() > 20 * w[:, :centre - 40].sum()


# ----------------------------------------------------------------------------- markers


def test_marker_grid_sizes():
    for grid in ((7, 9), (10, 14)):
        r = GelSightRenderer(markers=grid, seed=1)
        assert len(dark_blobs(r.reference())) == grid[0] * grid[1]


@pytest.mark.parametrize("direction_deg", [0.0, 90.0, 200.0, -60.0])
def test_markers_follow_friction_direction_and_grow_with_magnitude(renderer, direction_deg):
    phi = math.radians(direction_deg)
    base = dark_blobs(renderer.render(cable(force=1.5), frame_index=11))
    shifts = []
    for mag in (0.1, 0.25, 0.5, 0.8, 1.2):
        friction = (mag * math.cos(phi), mag * math.sin(phi))
        img = renderer.render(cable(force=1.5, friction=friction), frame_index=11)
        shifts.append(mean_shift(base, dark_blobs(img), max_px=16.0))
    shifts = np.array(shifts)
    angles = np.arctan2(shifts[:, 1], shifts[:, 0])
    err = np.degrees(np.abs(np.angle(np.exp(1j * (angles - phi)))))
    assert np.all(err < 10.0), err
    magnitude = np.linalg.norm(shifts, axis=1)
    assert np.all(np.diff(magnitude) > 0), magnitude


def test_normal_load_dilates_markers_away_from_the_cable(renderer):
    # cable along X through y = 0: markers above it (smaller v) move up, those below move down
    rest = dark_blobs(renderer.reference())
    pressed = dark_blobs(renderer.render(cable(force=4.0), frame_index=3))
    d = np.linalg.norm(pressed[:, None, :] - rest[None, :, :], axis=2)
    j = np.argmin(d, axis=1)
    dv = pressed[:, 1] - rest[j, 1]
    offset = rest[j, 1] - (GEOM.height_px - 1) / 2
    near = (np.abs(offset) > 10) & (np.abs(offset) < 60)
    assert near.sum() >= 10
    assert np.all(np.sign(dv[near]) == np.sign(offset[near]))


def test_markers_leaving_the_frame_disappear(renderer):
    rest = len(dark_blobs(renderer.render(cable(force=1.5), frame_index=2)))
    contact = cable(force=1.5, friction=(6.0, 0.0))
    pos, inside = renderer.marker_positions(contact)
    assert (~inside).sum() >= 3  # a big drag along +X pushes the right-hand markers out
    seen = dark_blobs(renderer.render(contact, frame_index=2))
    assert len(seen) == inside.sum() == rest - (~inside).sum()
    assert np.all(pos[~inside, 0] > GEOM.width_px - 1)


# ----------------------------------------------------------------------------- calibration


def test_ball_presses_appear_where_they_were_pressed(plain):
    ref = plain.reference()
    presses = plain.calibration_set(6, radius_m=0.002, seed=4)
    assert len(presses) == 6
    for img, press in presses:
        assert img.dtype == np.uint8
        assert 0 < press.depth_m < press.radius_m
        uc, vc, _, _ = imprint_moments(diff_weight(img, ref))
        x, y = GEOM.to_metres(uc, vc)
        assert math.hypot(x - press.x_m, y - press.y_m) < 0.15e-3
    again = plain.calibration_set(6, radius_m=0.002, seed=4)
    assert all(np.array_equal(a[0], b[0]) and a[1] == b[1]
               for a, b in zip(presses, again, strict=True))
    other = plain.calibration_set(6, radius_m=0.002, seed=5)
    assert other[0][1] != presses[0][1]


def test_deeper_ball_press_changes_more_pixels(plain):
    ref = plain.reference()
    area = [np.count_nonzero(diff_weight(plain.render_ball(BallPress(0, 0, 0.002, d), 1), ref))
            for d in (0.1e-3, 0.3e-3, 0.6e-3)]
    assert area[0] < area[1] < area[2]
    with pytest.raises(ValueError):
        plain.render_ball(BallPress(0, 0, 0.002, 0.003))


# ----------------------------------------------------------------------------- determinism


def test_same_seed_same_pixels_different_seed_different_noise():
    contact = cable(0.001, 0.3, 1.0, (0.4, 0.1))
    a = GelSightRenderer(seed=7)
    b = GelSightRenderer(seed=7)
    c = GelSightRenderer(seed=8)
    assert np.array_equal(a.reference(), b.reference())
    assert np.array_equal(a.render(contact, 5), b.render(contact, 5))
    assert np.array_equal(a.render(contact), b.render(contact))  # the unkeyed stream too
    assert not np.array_equal(a.render(contact, 5), c.render(contact, 5))
    assert not np.array_equal(a.render(contact, 5), a.render(contact, 6))


# ----------------------------------------------------------------------------- the sensor


class FakeClock(Clock):
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)


class Moving:
    """A contact that slides across the pad with time, counting how often it is asked."""

    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock
        self.calls = 0

    def y_at(self, t: float) -> float:
        return -0.004 + 0.02 * t

    def __call__(self) -> PadContact:
        self.calls += 1
        return cable(self.y_at(self.clock.t))


def test_sensor_frames_on_the_sim_clock_rendered_lazily():
    clock = FakeClock()
    contact = Moving(clock)
    sensor = SimTactileSensor("moving", contact, clock, seed=2)
    f0 = sensor.read()
    assert (f0.seq, f0.stamp_s, f0.sensor) == (0, 0.0, "moving")
    assert sensor.read() is f0 and contact.calls == 1  # same tick: no second render
    clock.t = 0.5 / 30
    assert sensor.read() is f0
    clock.t = 1 / 30
    f1 = sensor.read()
    assert f1.seq == 1 and f1.stamp_s == pytest.approx(1 / 30)
    clock.t = 10.2 / 30  # frames 2..9 were never read: skipped, the latest one is returned
    f10 = sensor.read()
    assert f10.seq == 10 and sensor.frames_rendered == 3
    ref = sensor.reference()
    assert ref.image.dtype == np.uint8 and np.array_equal(ref.image, sensor.renderer.reference())


def test_sensor_latency_returns_the_older_capture():
    clock = FakeClock()
    contact = Moving(clock)
    latency = 0.1
    sensor = SimTactileSensor("moving", contact, clock, seed=2, latency_s=latency)
    assert sensor.read().seq == -1  # nothing has arrived yet
    frames = {}
    for step in range(400):  # 1 ms physics steps, the backend polls after each
        clock.t = step * 1e-3
        sensor.poll()
        if step % 8 == 0:  # a 125 Hz control loop reads
            f = sensor.read()
            frames[f.seq] = f
            assert f.seq == max(math.floor((clock.t - latency) * 30 + 1e-6), -1)
    seq = max(frames)
    # the contact was recorded at the first physics step at or after the capture instant
    polled = next(s * 1e-3 for s in range(400) if math.floor(s * 1e-3 * 30 + 1e-6) >= seq)
    expected = sensor.renderer.render(cable(contact.y_at(polled)), frame_index=seq)
    assert not np.array_equal(frames[seq].image,
                              sensor.renderer.render(cable(contact.y_at(clock.t)), seq))
    assert np.array_equal(frames[seq].image, expected)
    assert frames[seq].stamp_s == pytest.approx(seq / 30)


def test_sensor_drops_frames_deterministically():
    def run(read_every: int) -> list[int]:
        clock = FakeClock()
        sensor = SimTactileSensor("fixed", Moving(clock), clock, seed=5, drop_probability=0.4,
                                  markers=(0, 0))
        seqs = []
        for step in range(0, 300 * 8, read_every):
            clock.t = step / (30 * 8)
            seqs.append(sensor.read().seq)
        return seqs

    seqs = run(8)  # exactly one read per capture instant
    assert seqs == sorted(seqs)
    delivered = set(seqs) - {-1}
    repeats = sum(a == b for a, b in itertools.pairwise(seqs))
    assert 120 < len(delivered) < 240 and repeats > 40  # ~60 % of 300 captures delivered
    assert run(8) == seqs
    # reading faster does not change which captures were lost
    assert set(run(3)) - {-1} == delivered


def test_sensor_restarts_when_the_clock_goes_back():
    clock = FakeClock()
    sensor = SimTactileSensor("moving", Moving(clock), clock)
    clock.t = 1.0
    assert sensor.read().seq == 30
    clock.t = 0.0
    assert sensor.read().seq == 0


def test_sensor_rejects_bad_options():
    clock = FakeClock()
    for kwargs in ({"rate_hz": 0.0}, {"latency_s": -0.1}, {"drop_probability": 1.0},
                   {"extra_noise_sigma": -1.0}):
        with pytest.raises(ValueError):
            SimTactileSensor("moving", PadContact, clock, **kwargs)


def test_extra_noise_adds_in_quadrature():
    clock = FakeClock()
    sensor = SimTactileSensor("moving", PadContact, clock, extra_noise_sigma=10.0)
    d = sensor.read().image.astype(float) - sensor.reference().image
    assert 11.0 < d.std() < 13.5  # sqrt(7^2 + 10^2) = 12.2, plus the reference's noise


@pytest.mark.parametrize(("theta_deg", "bend_per_m"), [(0.0, 0.0), (30.0, 0.0), (-50.0, 0.0),
                                                       (10.0, 10.0), (80.0, -10.0)])
def test_fast_graph_height_matches_segment_stamping(theta_deg, bend_per_m):
    # the one-pass height of a cable crossing the frame against the per-segment exact profile
    from cabletree.backends.pybullet import tactile

    r = GelSightRenderer(markers=(0, 0))
    s = np.linspace(-0.02, 0.02, 161)
    th = math.radians(theta_deg)
    pts = np.stack([s * math.cos(th) - 0.5 * bend_per_m * s ** 2 * math.sin(th),
                    0.001 + s * math.sin(th) + 0.5 * bend_per_m * s ** 2 * math.cos(th)], 1)
    body = r._contact_body(PadContact(pts, np.full(len(s), CABLE_R), 1.5, (0, 0), True))
    fast = tactile._graph_height(body, GEOM, 0, 120, 0, 160)
    assert fast is not None
    exact = np.zeros_like(fast)
    for seg in body.segments(tactile._STAMP_TOL_PX):
        tactile._stamp_segment(exact, seg, 0, 0, 0)
    peak = exact.max()
    assert peak > 3.0  # pixels of indentation: a real imprint
    assert np.abs(fast - exact).max() < 0.05 * peak


def test_sensor_latency_without_polls_records_at_reads():
    clock = FakeClock()
    contact = Moving(clock)
    sensor = SimTactileSensor("moving", contact, clock, seed=2, latency_s=0.05)
    read_times = [i / 125 for i in range(60)]
    frames = {}
    for t in read_times:
        clock.t = t
        f = sensor.read()
        frames[f.seq] = f
    seq = max(frames)
    recorded = next(t for t in read_times if math.floor(t * 30 + 1e-6) >= seq)
    expected = sensor.renderer.render(cable(contact.y_at(recorded)), frame_index=seq)
    assert np.array_equal(frames[seq].image, expected)
