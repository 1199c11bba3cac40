"""Surface slopes -> gel indentation depth by a free-boundary fast Poisson solve.

The slopes ``(gx, gy)`` of the indentation depth are integrated in the least-squares sense: the
depth ``d`` minimises ``sum (D d - g)^2`` over the faces between neighbouring pixels. Its normal
equations are the 5-point Laplacian with reflective (Neumann) borders, which the type-II DCT
diagonalises. This is the free-boundary form, because a cable imprint crosses the image
border, and a zero-border (DST) solve would pin the depth to zero there and misplace the imprint.
"""

from __future__ import annotations

import numpy as np
import scipy.fft

__all__ = ["PoissonSolver", "divergence"]


def divergence(gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """Divergence of a pixel-centred slope field, as the least-squares normal equations need it.

    The slope of the face between pixels ``i`` and ``i + 1`` is the mean of the two pixel slopes;
    faces on the border carry no flux (that is what makes the solve free-boundary).

    Args:
        gx: ``H x W`` depth change per pixel step along columns.
        gy: ``H x W`` depth change per pixel step along rows.

    Returns:
        ``H x W`` divergence, same dtype as ``gx``.
    """
    fx = 0.5 * (gx[:, 1:] + gx[:, :-1])
    fy = 0.5 * (gy[1:, :] + gy[:-1, :])
    div = np.zeros_like(gx)
    div[:, :-1] += fx
    div[:, 1:] -= fx
    div[:-1, :] += fy
    div[1:, :] -= fy
    return div


class PoissonSolver:
    """Integrates slope fields of one image size; eigenvalues are computed once.

    Args:
        height_px: rows of the slope fields.
        width_px: columns of the slope fields.
        dtype: working precision (float32 is twice as fast and accurate enough: slopes from
            8-bit images carry ~1e-2 relative noise).
        workers: FFT threads; 1 keeps the control loop's other core free.
    """

    def __init__(self, height_px: int, width_px: int, dtype: type = np.float32, workers: int = 1):
        self.shape = (int(height_px), int(width_px))
        self.dtype = np.dtype(dtype)
        self.workers = workers
        ky = np.arange(height_px)
        kx = np.arange(width_px)
        lam = (2.0 * np.cos(np.pi * ky / height_px) - 2.0)[:, None] + \
              (2.0 * np.cos(np.pi * kx / width_px) - 2.0)[None, :]
        lam[0, 0] = 1.0  # the mean is free; it is fixed by the caller's baseline
        self._inv_lam = (1.0 / lam).astype(self.dtype)
        self._inv_lam[0, 0] = 0.0

    def solve(self, gx: np.ndarray, gy: np.ndarray, step_m: float = 1.0) -> np.ndarray:
        """Depth whose slopes best match ``(gx, gy)``; zero mean.

        Args:
            gx: ``H x W`` slopes d(depth)/dx along columns (dimensionless, m/m).
            gy: ``H x W`` slopes d(depth)/dy along rows (dimensionless, m/m).
            step_m: pixel size, metres; the result is then in metres.

        Returns:
            ``H x W`` depth map with zero mean, in the units of ``step_m``.
        """
        if gx.shape != self.shape or gy.shape != self.shape:
            raise ValueError(f"slope fields must be {self.shape}, got {gx.shape} and {gy.shape}")
        gx = np.asarray(gx, dtype=self.dtype)
        gy = np.asarray(gy, dtype=self.dtype)
        rhs = scipy.fft.dctn(divergence(gx, gy), type=2, norm="ortho", workers=self.workers)
        rhs *= self._inv_lam
        depth = scipy.fft.idctn(rhs, type=2, norm="ortho", workers=self.workers)
        if step_m != 1.0:
            depth *= self.dtype.type(step_m)
        return depth
