"""Stillness detection: how many consecutive samples every module of the suit has been still."""

from __future__ import annotations

import numpy as np

__all__ = ["StillnessDetector"]


class StillnessDetector:
    """Counts consecutive samples in which every module is still.

    A sample is still when every present module's angular rate is below
    ``gyro_rad_s`` and its specific force is within ``accel_tol_g`` of 1 g;
    the run breaks when any module's gravity direction has turned more than
    ``tilt_deg`` since the run began (a slow sway that the rate test misses).
    """

    def __init__(self, gyro_rad_s: float = 0.25, accel_tol_g: float = 0.15, tilt_deg: float = 4.0) -> None:
        self.gyro_rad_s = gyro_rad_s
        self.accel_tol_g = accel_tol_g
        self.cos_tilt = float(np.cos(np.radians(tilt_deg)))
        self.run = 0
        self._ref: np.ndarray | None = None

    def reset(self) -> None:
        self.run = 0
        self._ref = None

    def update(self, gyro: np.ndarray, accel_g: np.ndarray) -> int:
        """Feed one sample (modules, 3) of each; returns the current still run length (samples)."""
        w2 = np.einsum("ij,ij->i", gyro, gyro)
        an = np.sqrt(np.einsum("ij,ij->i", accel_g, accel_g))
        still = bool((w2 < self.gyro_rad_s**2).all() and (np.abs(an - 1.0) < self.accel_tol_g).all())
        if still:
            unit = accel_g / an[:, None]
            if self._ref is None:
                self._ref = unit
            elif (np.einsum("ij,ij->i", unit, self._ref) < self.cos_tilt).any():
                self._ref = unit
                self.run = 0
        if not still:
            self.run = 0
            self._ref = None
            return 0
        self.run += 1
        return self.run
