"""Simulated GelSight fingertip: the true pad contact turned into uint8 images.

The renderer sees only the contact geometry the simulator hands it (:class:`PadContact`:
the cable centreline and radius in the pad frame, the normal and friction forces) and
produces what a GelSight camera would see; nothing but pixels leaves it.

Contact model (a Winkler foundation, chosen for being simple and monotone): the gel is a thin
elastic layer whose pressure is proportional to the local indentation, ``p = k * delta``
(``k = E / h``, Pa per metre). A cylinder of radius ``r`` pressed a depth ``d`` into it has a
contact half-width ``a = sqrt(2 r d)`` (parabolic profile) and carries a line load
``q = (4/3) k sqrt(2 r) d^(3/2)``. The cable lies between two parallel, symmetric pads, so at
every point of the centreline the indentation is ``d_i = max(0, r_i - c)``, where ``2 c`` is
the gap between the undeformed gel surfaces; ``c`` is solved (Brent) so that the line loads
over the part of the cable on the pad add up to the normal force. A thicker part (the plug)
therefore indents deeper and can lift the thin cable off the gel, as it does on the robot.

Image formation, per frame: the indentation profile of the cylinder (exact circle) along the
polyline, evaluated at half resolution in the contact's bounding box only; gel smoothing
(Gaussian) and Sobel slopes at half resolution, brought to full resolution by a Gaussian
pyramid step (``cv2.pyrUp``); shading by a table lookup (``cv2.remap``) of a three-light model
(red, green, blue lights 120 degrees apart, Lambertian plus a specular lobe, colour cross-talk
and a tone curve -- deliberately not a linear map that perception could simply invert) that
multiplies a precomputed background (light fall-off across the pad, vignetting and a fixed gel
texture); dark antialiased markers displaced by the shear field and by dilation; optical blur;
sensor noise and uint8 quantisation.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
from scipy.optimize import brentq

from cabletree.backends.base import Clock, TactileSensor
from cabletree.types import BallPress, PadContact, SensorGeometry, TactileFrame

__all__ = ["GelModel", "GelSightRenderer", "SimTactileSensor", "render_time_ms"]

_LUT_SIZE = 257
_LUT_MAX_SLOPE = 3.0
_NOISE_BANK = 8
_NOISE_MARGIN_PX = 24


@dataclass(frozen=True)
class GelModel:
    """Mechanical constants of the simulated gel.

    Args:
        foundation_stiffness_pa_per_m: Winkler modulus ``k = E / h`` (pressure per metre of
            indentation); default: E = 0.2 MPa over a 2 mm layer.
        shear_stiffness_n_per_m: lumped tangential stiffness; the gel surface in the contact
            moves by friction force / this (default: 1 N -> 0.5 mm).
        shear_decay_m: length over which the shear displacement fades outside the contact.
        dilation_gain: outward marker displacement per metre of local indentation.
        smoothing_m: Gaussian sigma of the gel's smoothing of the height map.
        max_depth_fraction: indentation is capped at this fraction of the radius.
    """

    foundation_stiffness_pa_per_m: float = 1.0e8
    shear_stiffness_n_per_m: float = 2000.0
    shear_decay_m: float = 1.5e-3
    dilation_gain: float = 0.6
    smoothing_m: float = 0.12e-3
    max_depth_fraction: float = 0.8


_DEFAULT_GEOMETRY = SensorGeometry()
_DEFAULT_GEL = GelModel()


class _Body:
    """The pressed body in full-resolution pixels: vertices, radius and depth at each.

    Args:
        uv: ``N x 2`` vertices ``(u, v)``.
        r_px: ``N`` radii.
        d_px: ``N`` indentation depths.
    """

    def __init__(self, uv: np.ndarray, r_px: np.ndarray, d_px: np.ndarray):
        self.uv, self.r_px, self.d_px = uv, r_px, d_px
        self._segments: dict[float | None, np.ndarray] = {}

    def segment_table(self, tol_px: float | None) -> np.ndarray:
        """Pressed segments as an ``8 x S`` table (rows u0 v0 u1 v1 r0 r1 d0 d1).

        Args:
            tol_px: simplify the polyline to within this (Douglas-Peucker) first; None takes
                vertices about every ``_MARKER_STEP_PX`` (for the marker field, which varies
                over millimetres: the chords' error is micrometres for curvature radii over
                0.1 m).
        """
        if tol_px not in self._segments:
            keep = (_subsample(self.uv, self.r_px, self.d_px, _MARKER_STEP_PX) if tol_px is None
                    else _simplify(self.uv, self.r_px, self.d_px, tol_px))
            su, sr, sd = self.uv[keep], self.r_px[keep], self.d_px[keep]
            if len(su) == 1:
                su, sr, sd = np.repeat(su, 2, axis=0), np.repeat(sr, 2), np.repeat(sd, 2)
            table = np.stack([su[:-1, 0], su[:-1, 1], su[1:, 0], su[1:, 1],
                              sr[:-1], sr[1:], sd[:-1], sd[1:]])
            self._segments[tol_px] = table[:, (sd[:-1] > 0) | (sd[1:] > 0)]
        return self._segments[tol_px]

    def segments(self, tol_px: float) -> list[_Segment]:
        """Pressed segments of the polyline simplified to within ``tol_px``."""
        return [_Segment._make(row) for row in self.segment_table(tol_px).T.tolist()]


_STAMP_TOL_PX = 0.3
"""Polyline simplification for the exact height map (the image's own scale)."""
_MARKER_STEP_PX = 64.0
"""Vertex spacing of the polyline the marker field is computed from (4 mm)."""


class _Segment(NamedTuple):
    """A piece of the pressed body in full-resolution pixel units (``d``: depth, px)."""

    u0: float
    v0: float
    u1: float
    v1: float
    r0: float
    r1: float
    d0: float
    d1: float


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


class GelSightRenderer:
    """Turns the true contact on one pad into GelSight images.

    Args:
        geometry: image size and scale.
        markers: marker grid ``(rows, cols)``: ``(7, 9)`` like the GelSight Mini, ``(10, 14)``
            like the R1.5; ``(0, 0)`` for none.
        seed: seeds the fixed gel texture and the noise.
        noise_sigma: standard deviation of the sensor noise on the 0-255 scale.
        gel: mechanical constants.
        blur: the camera's optical blur, a 3 x 3 binomial kernel (sigma about 0.7 px).
    """

    def __init__(
        self,
        geometry: SensorGeometry = _DEFAULT_GEOMETRY,
        markers: tuple[int, int] = (7, 9),
        seed: int = 0,
        noise_sigma: float = 7.0,
        gel: GelModel = _DEFAULT_GEL,
        blur: bool = True,
    ):
        rows, cols = (int(m) for m in markers)
        if rows < 0 or cols < 0:
            raise ValueError(f"marker grid must be (rows, cols) >= 0, got {markers}")
        if noise_sigma < 0:
            raise ValueError(f"noise_sigma must be >= 0, got {noise_sigma}")
        if geometry.height_px % 2 or geometry.width_px % 2:
            raise ValueError(f"image size must be even, got {geometry.height_px} x "
                             f"{geometry.width_px}")
        self.geometry = geometry
        self.markers = (rows, cols)
        self.seed = int(seed)
        self.noise_sigma = float(noise_sigma)
        self.gel = gel
        self.blur = bool(blur)
        self._rng = np.random.default_rng([self.seed, 0x6E1])
        self._base_f = self._make_background()
        self._base_u8 = np.clip(self._base_f + 0.5, 0, 255).astype(np.uint8)
        self._lut = self._make_shading_lut()
        self._grid = self._make_marker_grid()
        self._noise_pos, self._noise_neg = self._make_noise_bank()
        self._reference: np.ndarray | None = None
        self._idle: np.ndarray | None = None

    # ------------------------------------------------------------------ public API

    def render(self, contact: PadContact, frame_index: int | None = None) -> np.ndarray:
        """One image of the pad in the given contact state.

        Args:
            contact: the true contact on this pad, sensor frame.
            frame_index: makes the noise a function of ``(seed, frame_index)``; None draws it
                from the renderer's own seeded stream.

        Returns:
            ``H x W x 3`` uint8 RGB image.
        """
        body = self._contact_body(contact)
        fx, fy = contact.friction_force_n if body is not None else (0.0, 0.0)
        return self._compose(body, (float(fx), float(fy)), frame_index)

    def render_ball(self, press: BallPress, frame_index: int | None = None) -> np.ndarray:
        """One image of a ball of known radius pressed into the gel (a calibration frame).

        Args:
            press: ball centre on the pad, radius and indentation depth (all known).
            frame_index: as in :meth:`render`.

        Returns:
            ``H x W x 3`` uint8 RGB image.
        """
        if not (press.radius_m > 0 and 0 <= press.depth_m < press.radius_m):
            raise ValueError(f"a ball press needs radius > depth >= 0, got {press}")
        u, v = self.geometry.to_pixels(press.x_m, press.y_m)
        r = press.radius_m / self.geometry.m_per_px
        d = press.depth_m / self.geometry.m_per_px
        if d <= 0:
            return self._compose(None, (0.0, 0.0), frame_index)
        body = _Body(np.array([[u, v]], float), np.array([r]), np.array([d]))
        return self._compose(body, (0.0, 0.0), frame_index)

    def reference(self) -> np.ndarray:
        """The no-contact frame as a user records it: the mean of 8 captures, quantised."""
        if self._reference is None:
            acc = np.zeros(self._base_f.shape, np.float32)
            for i in range(8):
                acc += self._compose(None, (0.0, 0.0), frame_index=-1 - i)
            self._reference = np.clip(acc / 8.0 + 0.5, 0, 255).astype(np.uint8)
        return self._reference.copy()

    def calibration_set(
        self, n: int, radius_m: float = 0.002, seed: int = 0
    ) -> list[tuple[np.ndarray, BallPress]]:
        """Frames of a ball pressed at random known positions and depths.

        This is what a user records on a real sensor to calibrate colour -> slope.

        Args:
            n: number of presses.
            radius_m: ball radius.
            seed: chooses positions, depths and noise.

        Returns:
            ``(image, press)`` pairs.
        """
        rng = np.random.default_rng([int(seed), 0xCA1])
        half_x, half_y = (s / 2.0 for s in self.geometry.size_m)
        out = []
        for i in range(int(n)):
            depth = float(rng.uniform(0.1e-3, min(0.6e-3, 0.4 * radius_m)))
            a = math.sqrt(2.0 * radius_m * depth)
            # keep the whole imprint on the pad so every press carries full information
            mx, my = max(half_x - a - 0.5e-3, 0.0), max(half_y - a - 0.5e-3, 0.0)
            press = BallPress(float(rng.uniform(-mx, mx)), float(rng.uniform(-my, my)),
                              float(radius_m), depth)
            out.append((self.render_ball(press, frame_index=-(1 << 40) - (seed << 20) - i),
                        press))
        return out

    def contact_depth_m(self, contact: PadContact) -> np.ndarray:
        """Indentation depth at each centreline point under the contact model (ground truth).

        Args:
            contact: the true contact.

        Returns:
            ``N`` depths, metres (zeros without contact).
        """
        radius = np.broadcast_to(np.asarray(contact.radius_m, float),
                                 (len(contact.centreline_m),))
        c = self._solve_gap(contact)
        if c is None:
            return np.zeros(len(radius))
        return np.maximum(radius - c, 0.0)

    def marker_positions(self, contact: PadContact) -> tuple[np.ndarray, np.ndarray]:
        """Where the marker centres are under a contact (ground truth for tests).

        Args:
            contact: the true contact.

        Returns:
            ``(M x 2`` pixel positions ``(u, v)``, ``M`` booleans: inside the frame).
        """
        body = self._contact_body(contact)
        fx, fy = contact.friction_force_n if body is not None else (0.0, 0.0)
        pos = self._displaced_markers(body, (float(fx), float(fy)))
        return pos, self._inside(pos)

    # ------------------------------------------------------------------ contact model

    def _solve_gap(self, contact: PadContact) -> float | None:
        """Half the gap ``c`` between the undeformed pads that carries the normal force."""
        pts = np.asarray(contact.centreline_m, float).reshape(-1, 2)
        force = float(contact.normal_force_n)
        if not contact.in_contact or force <= 0 or len(pts) == 0:
            return None
        radius = np.broadcast_to(np.asarray(contact.radius_m, float), (len(pts),))
        if len(pts) > 1:
            pts, radius, length = _resample(pts, radius, step_m=0.5e-3)
        else:
            length = 2.0 * radius  # a point contact: taken as a cylinder one diameter long
        half_x, half_y = (s / 2.0 for s in self.geometry.size_m)
        # the part of the cable over the pad carries the load
        on_pad = (np.abs(pts[:, 0]) <= half_x) & (np.abs(pts[:, 1]) <= half_y)
        radius, length = radius[on_pad], length[on_pad]
        if float(length.sum()) <= 0.0:
            return None
        weight = length * (4.0 / 3.0) * np.sqrt(2.0 * radius)
        weight *= self.gel.foundation_stiffness_pa_per_m
        r_max = float(radius.max())
        c_lo = r_max * (1.0 - self.gel.max_depth_fraction)
        if float(np.ptp(radius)) < 1e-9:
            # uniform cable: F = sum(weight) * d^(3/2), solved in closed form
            depth = (force / float(weight.sum())) ** (2.0 / 3.0)
            return max(r_max - depth, c_lo)

        def excess(c: float) -> float:
            return float(np.dot(weight, np.maximum(radius - c, 0.0) ** 1.5)) - force

        if excess(c_lo) <= 0:
            return c_lo  # the gel bottoms out
        return float(brentq(excess, c_lo, r_max, xtol=1e-9))

    def _contact_body(self, contact: PadContact) -> _Body | None:
        """The pressed body in pixel units, clipped to the pad's surroundings."""
        c = self._solve_gap(contact)
        if c is None:
            return None
        g = self.geometry
        pts = np.asarray(contact.centreline_m, float).reshape(-1, 2)
        radius = np.broadcast_to(np.asarray(contact.radius_m, float), (len(pts),)).copy()
        depth = np.maximum(radius - c, 0.0)
        u, v = g.to_pixels(pts[:, 0], pts[:, 1])
        uv = np.stack([u, v], axis=1)
        r_px, d_px = radius / g.m_per_px, depth / g.m_per_px
        if len(uv) > 1:
            # keep the run of vertices whose segments come near the frame
            reach = float(r_px.max()) + 4.0
            lo = np.minimum(uv[:-1], uv[1:]) - reach
            hi = np.maximum(uv[:-1], uv[1:]) + reach
            near = np.flatnonzero((hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] <= g.width_px)
                                  & (lo[:, 1] <= g.height_px))
            if len(near) == 0:
                return None
            run = slice(int(near[0]), int(near[-1]) + 2)
            uv, r_px, d_px = uv[run], r_px[run], d_px[run]
        if not np.any(d_px > 0):
            return None
        return _Body(uv, r_px, d_px)

    # ------------------------------------------------------------------ image formation

    def _compose(self, body: _Body | None, friction_n: tuple[float, float],
                 frame_index: int | None) -> np.ndarray:
        if body is None and self._idle is not None:
            img = self._idle.copy()  # the flat gel looks the same every frame but for noise
        else:
            img = self._base_u8.copy()
            if body is not None:
                self._shade_contact(img, body)
            if self.markers[0] and self.markers[1]:
                self._draw_markers(img, self._displaced_markers(body, friction_n))
            if self.blur:
                cv2.GaussianBlur(img, (3, 3), 0, dst=img)
            if body is None:
                self._idle = img.copy()
        if self.noise_sigma > 0:
            self._add_noise(img, frame_index)
        return img

    def _shade_contact(self, img: np.ndarray, body: _Body) -> None:
        g = self.geometry
        sigma_half = max(self.gel.smoothing_m / g.m_per_px / 2.0, 0.3)
        pad = math.ceil(3 * sigma_half) + 3
        reach = float(body.r_px.max())
        lo_u, hi_u = body.uv[:, 0].min() - reach, body.uv[:, 0].max() + reach
        lo_v, hi_v = body.uv[:, 1].min() - reach, body.uv[:, 1].max() + reach
        # half-resolution window (index j <-> full-res column 2 j), padded for the smoothing
        W2, H2 = g.width_px // 2, g.height_px // 2
        j0 = max(math.floor(lo_u / 2) - pad, 0)
        j1 = min(math.ceil(hi_u / 2) + pad + 1, W2)
        i0 = max(math.floor(lo_v / 2) - pad, 0)
        i1 = min(math.ceil(hi_v / 2) + pad + 1, H2)
        if j1 <= j0 or i1 <= i0:
            return
        height = _graph_height(body, g, i0, i1, j0, j1)
        if height is None:
            height = np.zeros((i1 - i0, j1 - j0), np.float32)
            for s in body.segments(_STAMP_TOL_PX):
                _stamp_segment(height, s, i0, j0, pad)
        if not height.any():
            return
        cv2.GaussianBlur(height, (0, 0), sigma_half, dst=height,
                         borderType=cv2.BORDER_REPLICATE)
        # slopes dh/du, dh/dv in full-res pixel units (samples are 2 px apart) -> LUT index
        step = 2.0 * _LUT_MAX_SLOPE / (_LUT_SIZE - 1)
        scale = 1.0 / (8.0 * 2.0 * step)
        centre = (_LUT_SIZE - 1) / 2.0
        gx = cv2.Sobel(height, cv2.CV_32F, 1, 0, ksize=3, scale=scale, delta=centre,
                       borderType=cv2.BORDER_REPLICATE)
        gy = cv2.Sobel(height, cv2.CV_32F, 0, 1, ksize=3, scale=scale, delta=centre,
                       borderType=cv2.BORDER_REPLICATE)
        # shade at half resolution (the gel has no detail finer than its smoothing), then one
        # pyramid step up; the ratio is exactly 1 where the gel is flat, so the window's seams
        # do not show
        ratio = cv2.remap(self._lut, cv2.merge([gx, gy]), None, cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
        ratio = cv2.pyrUp(ratio)
        rows = slice(2 * i0, 2 * i1)
        cols = slice(2 * j0, 2 * j1)
        shaded = cv2.multiply(self._base_f[rows, cols], ratio)
        img[rows, cols] = cv2.convertScaleAbs(shaded)

    def _displaced_markers(self, body: _Body | None,
                           friction_n: tuple[float, float]) -> np.ndarray:
        grid = self._grid
        if body is None or len(grid) == 0:
            return grid.copy()
        g, gel = self.geometry, self.gel
        seg = body.segment_table(None)
        if seg.shape[1] == 0:
            return grid.copy()
        gu, gv = self._grid_u, self._grid_v  # M x 1

        def field(seg: np.ndarray) -> tuple[np.ndarray, ...]:
            # nearest point of each segment to each marker, and the contact half-width there
            u0, v0, r0, d0 = seg[0], seg[1], seg[4], seg[6]
            eu, ev = seg[2] - u0, seg[3] - v0
            ru, rv = gu - u0, gv - v0
            t = np.clip((ru * eu + rv * ev) / np.maximum(eu * eu + ev * ev, 1e-12), 0.0, 1.0)
            au, av = ru - t * eu, rv - t * ev
            dist = np.sqrt(au * au + av * av)
            r, d = r0 + t * (seg[5] - r0), d0 + t * (seg[7] - d0)
            a = np.sqrt(np.maximum(2.0 * r * d - d * d, 0.0))
            gap = np.where(d > 0, np.maximum(dist - a, 0.0), np.inf)
            return gap, dist, au, av, a, d

        gap, dist, au, av, a, d = field(seg)
        if seg.shape[1] > 1:  # redo the nearest segment alone, per marker
            k = np.argmin(gap, axis=1)
            gap, dist, au, av, a, d = field(seg[:, k, None])
        gap_k, dist_k, au_k, av_k, a_k, d_k = (x[:, 0] for x in (gap, dist, au, av, a, d))
        decay_px = gel.shear_decay_m / g.m_per_px
        fade = np.exp(-0.5 * (gap_k / decay_px) ** 2)
        shear_px = np.asarray(friction_n) / (gel.shear_stiffness_n_per_m * g.m_per_px)
        # dilation: outward from the contact, growing across it, fading outside
        profile = np.where(dist_k < a_k, dist_k / np.maximum(a_k, 1e-9), fade)
        push = gel.dilation_gain * d_k * profile / np.maximum(dist_k, 1e-9)
        out = self._grid.copy()
        out[:, 0] += fade * shear_px[0] + push * au_k
        out[:, 1] += fade * shear_px[1] + push * av_k
        return out

    def _inside(self, pos: np.ndarray) -> np.ndarray:
        g = self.geometry
        return ((pos[:, 0] >= 0) & (pos[:, 0] <= g.width_px - 1)
                & (pos[:, 1] >= 0) & (pos[:, 1] <= g.height_px - 1))

    def _draw_markers(self, img: np.ndarray, pos: np.ndarray) -> None:
        shift = 4
        radius = round(self._marker_radius_px * (1 << shift))
        inside = self._inside(pos)  # a marker pushed off the gel's visible area is gone
        fixed = np.round(pos[inside] * (1 << shift)).astype(np.int64).tolist()
        for u, v in fixed:
            cv2.circle(img, (u, v), radius, _MARKER_RGB, -1, cv2.LINE_AA, shift)

    def _add_noise(self, img: np.ndarray, frame_index: int | None) -> None:
        if frame_index is None:
            b, dy, dx = self._rng.integers(0, [_NOISE_BANK, _NOISE_MARGIN_PX, _NOISE_MARGIN_PX])
        else:
            # a hash of (seed, frame) picks the noise: cheaper than a new Generator per frame
            key = _mix64(_mix64(self.seed) ^ (frame_index & 0xFFFFFFFFFFFFFFFF))
            b = key % _NOISE_BANK
            dy = (key >> 8) % _NOISE_MARGIN_PX
            dx = (key >> 24) % _NOISE_MARGIN_PX
        h, w = img.shape[:2]
        cv2.add(img, self._noise_pos[b, dy:dy + h, dx:dx + w], dst=img)
        cv2.subtract(img, self._noise_neg[b, dy:dy + h, dx:dx + w], dst=img)

    # ------------------------------------------------------------------ precomputation

    def _make_background(self) -> np.ndarray:
        """Lit, vignetted, textured gel with no contact, float32 RGB."""
        g = self.geometry
        v, u = np.mgrid[0:g.height_px, 0:g.width_px].astype(np.float32)
        cu, cv = (g.width_px - 1) / 2.0, (g.height_px - 1) / 2.0
        half_diag = math.hypot(cu, cv)
        xn, yn = (u - cu) / half_diag, (v - cv) / half_diag
        base = np.empty((g.height_px, g.width_px, 3), np.float32)
        level = (150.0, 135.0, 160.0)
        for c, az in enumerate(np.radians(_LIGHT_AZIMUTH_DEG)):
            # each LED sits at the pad's rim: brighter on its side
            toward = xn * math.cos(az) + yn * math.sin(az)
            base[..., c] = level[c] * (1.0 + 0.22 * toward + 0.05 * toward ** 2)
        vignette = 1.0 - 0.28 * (xn ** 2 + yn ** 2) ** 1.3
        texture = self._rng.standard_normal((g.height_px // 8, g.width_px // 8))
        texture = cv2.resize(texture.astype(np.float32), (g.width_px, g.height_px),
                             interpolation=cv2.INTER_CUBIC)
        base *= (vignette * (1.0 + 0.015 * texture))[..., None]
        return base

    def _make_shading_lut(self) -> np.ndarray:
        """Colour ratio (contact / flat) as a function of the surface slopes, S x S x 3."""
        s = np.linspace(-_LUT_MAX_SLOPE, _LUT_MAX_SLOPE, _LUT_SIZE)
        gy, gx = np.meshgrid(s, s, indexing="ij")  # rows: dh/dv, columns: dh/du

        def channels(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
            n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
            n /= np.linalg.norm(n, axis=-1, keepdims=True)
            view = np.array([0.0, 0.0, 1.0])
            light = []
            for az in np.radians(_LIGHT_AZIMUTH_DEG):
                el = math.radians(_LIGHT_ELEVATION_DEG)
                ldir = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az),
                                 math.sin(el)])
                half = _unit(ldir + view)
                lam = np.maximum(n @ ldir, 0.0)
                spec = np.maximum(n @ half, 0.0) ** 24
                light.append(0.18 + 0.82 * lam + 0.35 * spec)
            light = np.stack(light, axis=-1)
            return light @ _CROSSTALK.T

        ratio = channels(gx, gy) / channels(np.zeros(1), np.zeros(1))
        # the camera's tone curve, and a little darkening of steep walls (gel scattering)
        steep = 1.0 / (1.0 + 0.08 * (gx ** 2 + gy ** 2))
        ratio = ratio ** 0.8 * steep[..., None]
        return np.ascontiguousarray(ratio.astype(np.float32))

    def _make_marker_grid(self) -> np.ndarray:
        rows, cols = self.markers
        g = self.geometry
        if not rows or not cols:
            self._marker_radius_px = 0.0
            return np.zeros((0, 2))
        su, sv = g.width_px / cols, g.height_px / rows
        self._marker_radius_px = float(np.clip(0.15 * min(su, sv), 2.5, 6.0))
        vv, uu = np.mgrid[0:rows, 0:cols]
        grid = np.stack([(uu.ravel() + 0.5) * su - 0.5, (vv.ravel() + 0.5) * sv - 0.5], axis=1)
        self._grid_u, self._grid_v = grid[:, :1].copy(), grid[:, 1:].copy()
        return grid

    def _make_noise_bank(self) -> tuple[np.ndarray, np.ndarray]:
        g = self.geometry
        shape = (_NOISE_BANK, g.height_px + _NOISE_MARGIN_PX, g.width_px + _NOISE_MARGIN_PX, 3)
        if self.noise_sigma <= 0:
            return np.zeros((0, *shape[1:]), np.uint8), np.zeros((0, *shape[1:]), np.uint8)
        noise = np.rint(self._rng.standard_normal(shape, np.float32) * self.noise_sigma)
        noise = np.clip(noise, -255, 255)
        return (np.maximum(noise, 0).astype(np.uint8), np.maximum(-noise, 0).astype(np.uint8))


_LIGHT_AZIMUTH_DEG = (90.0, 210.0, 330.0)
"""Azimuths of the red, green and blue lights in the image plane (from +u toward +v)."""
_LIGHT_ELEVATION_DEG = 35.0
_MARKER_RGB = (28, 26, 30)
_CROSSTALK = np.array([[1.0, 0.12, 0.08], [0.10, 1.0, 0.14], [0.09, 0.11, 1.0]])
"""How much of each light (columns) each camera channel (rows) sees."""


def _graph_height(body: _Body, g: SensorGeometry, i0: int, i1: int, j0: int, j1: int
                  ) -> np.ndarray | None:
    """Height window of a cable that crosses the whole frame as a graph v(u) (or u(v)).

    The common case while following: one pass over the window instead of one per segment.
    The distance to the axis is taken across the local tangent (exact for a straight cable,
    off by ``kappa s^2 / 2`` for a curved one: below 0.2 px for curvature radii over 0.1 m).
    Returns None when the cable is not such a graph (it ends on the pad, turns back, or is
    steeper than 50 degrees to the chosen axis).
    """
    uv = body.uv
    if len(uv) < 2:
        return None
    # the ends must lie beyond the frame by more than the contact half-width, or their caps
    # would show
    r, d = body.r_px, body.d_px
    reach = float(np.sqrt(np.maximum(2.0 * r * d - d * d, 0.0)).max()) + 2.0
    size = (g.width_px, g.height_px)
    for axis in (0, 1):
        a, b = uv[:, axis], uv[:, 1 - axis]
        da = np.diff(a)
        if not (np.all(da > 1e-9) or np.all(da < -1e-9)):
            continue
        if a.min() > -reach or a.max() < size[axis] - 1 + reach:
            continue
        slope = np.diff(b) / da
        if np.abs(slope).max() > 1.2:
            continue
        order = slice(None) if da[0] > 0 else slice(None, None, -1)
        a, b, r, d = a[order], b[order], body.r_px[order], body.d_px[order]
        slope = slope[order]
        vert_slope = np.concatenate([slope[:1], 0.5 * (slope[:-1] + slope[1:]), slope[-1:]])
        if axis == 0:
            along = 2.0 * np.arange(j0, j1)
            across = (2.0 * np.arange(i0, i1, dtype=np.float32))[:, None]
        else:
            along = 2.0 * np.arange(i0, i1)
            across = (2.0 * np.arange(j0, j1, dtype=np.float32))[None, :]
        centre = np.interp(along, a, b).astype(np.float32)
        cos = (1.0 / np.sqrt(1.0 + np.interp(along, a, vert_slope) ** 2)).astype(np.float32)
        rr = np.interp(along, a, r).astype(np.float32)
        dd = np.interp(along, a, d).astype(np.float32)
        if axis == 0:
            centre, cos, rr, dd = centre[None, :], cos[None, :], rr[None, :], dd[None, :]
        else:
            centre, cos, rr, dd = centre[:, None], cos[:, None], rr[:, None], dd[:, None]
        s = (across - centre) * cos
        s *= s
        np.subtract(rr * rr, s, out=s)
        np.maximum(s, 0.0, out=s)
        np.sqrt(s, out=s)
        s += dd - rr
        np.maximum(s, 0.0, out=s)
        return s
    return None


def _stamp_segment(height: np.ndarray, s: _Segment, i0: int, j0: int, pad: int) -> None:
    """Max the indentation of one segment into a half-resolution height window (px units)."""
    r = max(s.r0, s.r1)
    ja = max(math.floor((min(s.u0, s.u1) - r) / 2) - j0, 0)
    jb = min(math.ceil((max(s.u0, s.u1) + r) / 2) + 1 - j0, height.shape[1])
    ia = max(math.floor((min(s.v0, s.v1) - r) / 2) - i0, 0)
    ib = min(math.ceil((max(s.v0, s.v1) + r) / 2) + 1 - i0, height.shape[0])
    if jb <= ja or ib <= ia:
        return
    du = (np.arange(ja, jb, dtype=np.float32) + j0) * 2.0 - np.float32(s.u0)
    dv = (np.arange(ia, ib, dtype=np.float32) + i0) * 2.0 - np.float32(s.v0)
    du, dv = du[None, :], dv[:, None]
    eu, ev = s.u1 - s.u0, s.v1 - s.v0
    l2 = eu * eu + ev * ev
    if l2 > 1e-9:
        t = np.clip((du * np.float32(eu / l2)) + (dv * np.float32(ev / l2)), 0.0, 1.0)
        su = du - t * np.float32(eu)
        sv = dv - t * np.float32(ev)
        s2 = su * su + sv * sv
    else:
        t = None
        s2 = du * du + dv * dv
    if t is not None and (s.r0 != s.r1 or s.d0 != s.d1):
        rr = s.r0 + t * np.float32(s.r1 - s.r0)
        dd = s.d0 + t * np.float32(s.d1 - s.d0)
        h = dd - rr + np.sqrt(np.maximum(rr * rr - s2, 0.0))
    else:
        h = np.float32(s.d0 - s.r0) + np.sqrt(np.maximum(np.float32(s.r0 * s.r0) - s2, 0.0))
    win = height[ia:ib, ja:jb]
    np.maximum(win, h, out=win)


def _resample(pts: np.ndarray, radius: np.ndarray, step_m: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Midpoints of pieces at most about ``step_m`` long along a polyline, radii, lengths."""
    seg = np.sqrt(np.sum(np.diff(pts, axis=0) ** 2, axis=1))
    if seg.max() <= step_m * 1.01:  # dense already (the simulator samples every 0.5 mm)
        return 0.5 * (pts[1:] + pts[:-1]), 0.5 * (radius[1:] + radius[:-1]), seg
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(s[-1])
    n = max(math.ceil(total / step_m), 1)
    q = (np.arange(n) + 0.5) * (total / n)
    mid = np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], axis=1)
    return mid, np.interp(q, s, radius), np.full(n, total / n)


def _mix64(x: int) -> int:
    """SplitMix64 finaliser: a well-spread 64-bit hash of an integer."""
    x = (x + 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    return x ^ (x >> 31)


def _subsample(uv: np.ndarray, r_px: np.ndarray, d_px: np.ndarray, step_px: float
               ) -> np.ndarray:
    """Indices of vertices about ``step_px`` apart, keeping both ends and every vertex where
    the radius or depth changes."""
    n = len(uv)
    if n <= 2:
        return np.arange(n)
    arc = np.concatenate([[0.0], np.cumsum(np.sqrt(np.sum(np.diff(uv, axis=0) ** 2, axis=1)))])
    picks = np.searchsorted(arc, np.arange(0.0, arc[-1], step_px))
    change = np.flatnonzero((np.diff(r_px) != 0) | (np.diff(d_px) != 0))
    return np.unique(np.concatenate([picks, change, change + 1, [n - 1]]))


def _simplify(uv: np.ndarray, r_px: np.ndarray, d_px: np.ndarray, tol_px: float) -> np.ndarray:
    """Indices of the vertices to keep: Douglas-Peucker per run of constant radius and depth.

    Fewer, longer segments make the height map cheaper; a vertex where the radius or depth
    changes is always kept.
    """
    n = len(uv)
    if n <= 2:
        return np.arange(n)
    change = np.flatnonzero((np.abs(np.diff(r_px)) > 1e-6) | (np.abs(np.diff(d_px)) > 1e-6))
    breaks = sorted({0, n - 1, *change.tolist(), *(change + 1).tolist()})
    keep: list[int] = []
    for a, b in itertools.pairwise(breaks):
        if b - a < 2:
            keep.extend([a, b])
            continue
        run = uv[a:b + 1].astype(np.float32).reshape(-1, 1, 2)
        approx = cv2.approxPolyDP(run, tol_px, False).reshape(-1, 2)
        # approxPolyDP returns points, not indices: find them in the run (they are a subset)
        gap = np.sum((run.reshape(1, -1, 2) - approx[:, None, :]) ** 2, axis=2)
        keep.extend((a + np.argmin(gap, axis=1)).tolist())
    return np.unique(np.asarray(keep))


def render_time_ms(
    geometry: SensorGeometry = _DEFAULT_GEOMETRY,
    markers: tuple[int, int] = (7, 9),
    frames: int = 300,
    seed: int = 0,
    threads: int = 1,
) -> dict[str, float]:
    """Time the renderer on a seeded mix of following contacts (for ``bench speed``).

    The contacts are what a pad sees while following: a cable at y within +-4 mm and theta
    within +-45 degrees, normal force 0.3-3 N, friction up to 1 N, one in ten the plug, one in
    ten no contact. Times per frame: wall clock, and the calling thread's CPU time (which
    other processes on a shared machine do not inflate; with one OpenCV thread all the work
    runs on the calling thread).

    Args:
        geometry: image size and scale.
        markers: marker grid.
        frames: frames to time.
        seed: chooses the contacts.
        threads: OpenCV threads during the measurement (1 = one core); restored afterwards.

    Returns:
        ``median_ms``, ``p90_ms``, ``mean_ms`` (wall) and ``cpu_median_ms`` per frame.
    """
    import time

    rng = np.random.default_rng([int(seed), 0xBE7C])
    renderer = GelSightRenderer(geometry, markers, seed=int(seed))
    contacts = []
    s = np.linspace(-0.03, 0.03, 61)
    for _ in range(int(frames)):
        kind = rng.random()
        if kind < 0.1:
            contacts.append(PadContact())
            continue
        y0, theta = rng.uniform(-0.004, 0.004), rng.uniform(-math.pi / 4, math.pi / 4)
        bend = rng.uniform(-8.0, 8.0)  # gentle curvature, 1/m
        pts = np.stack([s * math.cos(theta) - 0.5 * bend * s ** 2 * math.sin(theta),
                        y0 + s * math.sin(theta) + 0.5 * bend * s ** 2 * math.cos(theta)], 1)
        radius = np.full(len(s), 0.00175)
        if kind > 0.9:
            radius = np.where(s > rng.uniform(-0.008, 0.008), 0.003, 0.0011)
        friction = rng.uniform(-1.0, 1.0, 2)
        contacts.append(PadContact(pts, radius, float(rng.uniform(0.3, 3.0)),
                                   (float(friction[0]), float(friction[1])), True))
    previous = cv2.getNumThreads()
    cv2.setNumThreads(int(threads))
    try:
        renderer.render(contacts[0], frame_index=0)  # warm caches
        wall = np.empty(len(contacts))
        cpu = np.empty(len(contacts))
        for i, contact in enumerate(contacts):
            c0, t0 = time.thread_time(), time.perf_counter()
            renderer.render(contact, frame_index=i)
            wall[i], cpu[i] = time.perf_counter() - t0, time.thread_time() - c0
    finally:
        cv2.setNumThreads(previous)
    return {"median_ms": float(np.median(wall) * 1e3),
            "p90_ms": float(np.percentile(wall, 90) * 1e3),
            "mean_ms": float(wall.mean() * 1e3),
            "cpu_median_ms": float(np.median(cpu) * 1e3)}


class SimTactileSensor(TactileSensor):
    """A simulated GelSight fingertip producing frames on the sim clock.

    Frames are captured at multiples of ``1 / rate_hz`` on the clock and rendered lazily: a
    :meth:`read` renders only when a new capture instant has passed since the last frame.
    With ``latency_s > 0`` the frame returned at time ``t`` is the one captured at
    ``t - latency_s``; the contact at a capture instant is recorded by the first :meth:`poll`
    or :meth:`read` after it (a backend that polls after every physics step records it within
    one step; otherwise within one read period). Before the first frame is available
    :meth:`read` returns the reference image with ``seq = -1``. A capture is lost with
    probability ``drop_probability`` (seeded per capture index); :meth:`read` then keeps
    returning the previous frame. ``seq`` is the capture index, so skipped or lost frames show
    as gaps.

    Args:
        name: the sensor's name (``"moving"``, ``"fixed"``).
        contact_fn: returns the true contact on this pad now.
        clock: the sim clock.
        geometry: image size and scale.
        rate_hz: capture rate on the sim clock.
        seed: seeds the renderer and the drops.
        markers: marker grid ``(rows, cols)``.
        latency_s: delay from capture to availability.
        drop_probability: chance that a capture is lost, in ``[0, 1)``.
        extra_noise_sigma: noise added (in quadrature) to the default sensor noise.
    """

    def __init__(
        self,
        name: str,
        contact_fn: Callable[[], PadContact],
        clock: Clock,
        geometry: SensorGeometry = _DEFAULT_GEOMETRY,
        rate_hz: float = 30.0,
        seed: int = 0,
        markers: tuple[int, int] = (7, 9),
        latency_s: float = 0.0,
        drop_probability: float = 0.0,
        extra_noise_sigma: float = 0.0,
    ):
        super().__init__(name, geometry)
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"tactile sensor '{name}': rate_hz must be > 0, got {rate_hz}")
        if not (math.isfinite(latency_s) and latency_s >= 0):
            raise ValueError(f"tactile sensor '{name}': latency_s must be >= 0, got {latency_s}")
        if not 0.0 <= drop_probability < 1.0:
            raise ValueError(f"tactile sensor '{name}': drop_probability must be in [0, 1), "
                             f"got {drop_probability}")
        if not extra_noise_sigma >= 0:
            raise ValueError(f"tactile sensor '{name}': extra_noise_sigma must be >= 0, "
                             f"got {extra_noise_sigma}")
        self.contact_fn = contact_fn
        self.clock = clock
        self.rate_hz = float(rate_hz)
        self.latency_s = float(latency_s)
        self.drop_probability = float(drop_probability)
        self.seed = int(seed)
        self.renderer = GelSightRenderer(geometry, markers, seed,
                                         noise_sigma=math.hypot(7.0, extra_noise_sigma))
        self.frames_rendered = 0
        self.reset()

    def reset(self) -> None:
        """Forget frames and recorded contacts (the clock restarted)."""
        self._frame: TactileFrame | None = None
        self._last_k = -1
        self._history: deque[tuple[int, PadContact]] = deque()

    def _index(self, t: float) -> int:
        # the small epsilon keeps t = k / rate (computed in floating point) inside frame k
        return math.floor(t * self.rate_hz + 1e-6)

    def poll(self) -> None:
        """Record the contact at a capture instant that has just passed (for latency)."""
        if self.latency_s <= 0:
            return
        k = self._index(self.clock.now())
        if self._history and k < self._history[-1][0]:
            self.reset()
        if not self._history or self._history[-1][0] < k:
            self._history.append((k, self.contact_fn()))
            oldest = self._index(self.clock.now() - self.latency_s) - 1
            while len(self._history) > 1 and self._history[1][0] <= oldest:
                self._history.popleft()

    def _dropped(self, k: int) -> bool:
        if self.drop_probability <= 0:
            return False
        return bool(np.random.default_rng([self.seed, 0xD0, k]).random()
                    < self.drop_probability)

    def _contact_at(self, k: int) -> PadContact:
        if self.latency_s > 0:
            best = None
            for kk, contact in self._history:
                if kk <= k:
                    best = contact
            if best is not None:
                return best
        return self.contact_fn()

    def read(self) -> TactileFrame:
        """The latest frame available on the clock (see the class notes)."""
        self.poll()
        k = self._index(self.clock.now() - self.latency_s)
        if k < self._last_k:
            self.reset()  # the clock went back: a new episode
        if k < 0:
            return TactileFrame(self.renderer.reference(), 0.0, -1, self.name)
        if k > self._last_k:
            for cand in range(k, max(self._last_k, k - 1000), -1):
                if not self._dropped(cand):
                    image = self.renderer.render(self._contact_at(cand), frame_index=cand)
                    self.frames_rendered += 1
                    self._frame = TactileFrame(image, cand / self.rate_hz, cand, self.name)
                    break
            self._last_k = k
        if self._frame is None:  # every capture so far was lost
            return TactileFrame(self.renderer.reference(), 0.0, -1, self.name)
        return self._frame

    def reference(self) -> TactileFrame:
        """The no-contact frame (mean of several captures, as a user records it)."""
        return TactileFrame(self.renderer.reference(), 0.0, -1, self.name)
