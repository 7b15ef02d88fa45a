"""Curvature-continuous reference lines: the station frame every road, lane and connector lives in.

Bends and turns are quintic Hermite curves with zero second derivative at both ends, so the
curvature ramps from 0 and back (no yaw-acceleration spike for a vehicle following it; the PDM
comfort metric would see one on a plain circular fillet).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def quintic(p0, t0, p1, t1, n: int = 200) -> np.ndarray:
    """Quintic Hermite p0→p1 with end tangents t0, t1 and zero end curvature.  → (n, 2)"""
    u = np.linspace(0.0, 1.0, n)[:, None]
    h0 = 1 - 10 * u**3 + 15 * u**4 - 6 * u**5
    h1 = u - 6 * u**3 + 8 * u**4 - 3 * u**5
    h4 = -4 * u**3 + 7 * u**4 - 3 * u**5
    h5 = 10 * u**3 - 15 * u**4 + 6 * u**5
    return h0 * np.asarray(p0) + h1 * np.asarray(t0) + h4 * np.asarray(t1) + h5 * np.asarray(p1)


def unit(angle) -> np.ndarray:
    angle = np.asarray(angle, dtype=np.float64)
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def smootherstep(tau) -> np.ndarray:
    """6τ⁵ − 15τ⁴ + 10τ³ on [0, 1]: zero slope and curvature at both ends (lane changes)."""
    tau = np.minimum(np.maximum(tau, 0.0), 1.0)
    return tau**3 * (tau * (6 * tau - 15) + 10)


def smootherstep_slope(tau) -> np.ndarray:
    tau = np.minimum(np.maximum(tau, 0.0), 1.0)
    return 30 * tau**2 * (tau - 1) ** 2


@dataclass(frozen=True)
class RefLine:
    """A curve sampled at K uniform stations 0 … length (metres of arc length)."""

    xy: np.ndarray  # (K, 2)
    heading: np.ndarray  # (K,) unwrapped, radians
    curvature: np.ndarray  # (K,) 1/m, positive = turning left
    length: float

    @property
    def step(self) -> float:
        return self.length / (len(self.xy) - 1)

    def frame(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Point (..., 2) and heading (...) at stations s; linear extrapolation past the ends."""
        s = np.asarray(s, dtype=np.float64)
        k = len(self.xy)
        f = s / self.step
        i = np.clip(np.floor(f).astype(np.int64), 0, k - 2)
        w = f - i
        inside = (s >= 0) & (s <= self.length)
        heading = np.where(inside, self.heading[i] * (1 - np.clip(w, 0, 1)) + self.heading[i + 1] * np.clip(w, 0, 1),
                           np.where(s < 0, self.heading[0], self.heading[-1]))
        xy = self.xy[i] * (1 - w)[..., None] + self.xy[i + 1] * w[..., None]
        end = np.where((s < 0)[..., None], self.xy[0] + s[..., None] * unit(self.heading[0]),
                       self.xy[-1] + (s - self.length)[..., None] * unit(self.heading[-1]))
        return np.where(inside[..., None], xy, end), heading

    def offset(self, d, s=None) -> np.ndarray:
        """Points at lateral offset d (positive = left) at stations s (default: every sample)."""
        if s is None:
            xy, h = self.xy, self.heading
        else:
            xy, h = self.frame(s)
        return xy + np.asarray(d, dtype=np.float64)[..., None] * unit(np.asarray(h) + np.pi / 2)

    def reversed(self) -> "RefLine":
        return RefLine(self.xy[::-1].copy(), self.heading[::-1] + np.pi, -self.curvature[::-1], self.length)


def resample(points: np.ndarray, step: float = 1.0) -> RefLine:
    """Uniform-station RefLine through a dense polyline (M, 2)."""
    points = np.asarray(points, dtype=np.float64)
    seg = np.hypot(*np.diff(points, axis=0).T)
    keep = np.concatenate([[True], seg > 1e-9])
    points = points[keep]
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
    length = float(cum[-1])
    n = max(3, int(np.ceil(length / step)) + 1)
    s = np.linspace(0.0, length, n)
    xy = np.column_stack([np.interp(s, cum, points[:, 0]), np.interp(s, cum, points[:, 1])])
    d = np.gradient(xy, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    curvature = np.gradient(heading) / (length / (n - 1))
    return RefLine(xy, heading, curvature, length)


def offset_polygon(ref: RefLine, d_left: float, d_right: float) -> np.ndarray:
    """Closed ring (2K+1, 2) between two offsets (left > right) along the whole line."""
    left = ref.offset(d_left)
    right = ref.offset(d_right)
    ring = np.concatenate([left, right[::-1], left[:1]])
    return ring
