"""Arbitrary-precision reference of the closed-form rotation (mpmath, default 50 digits).

An independent transcription of the closed form of `docs/MODEL.md` in its `arcsin` form
(phases through `asin`, where the fast map uses `atan2`), evaluated with `mpmath` at `dps`
digits. It is slow (a few hundred microseconds a point) and exists only to arbitrate: where
the float64 exact map (`tumbler_ode.core.exact`) and another float64 implementation disagree,
this says which one is right to the last digit. Inputs are rounded to float64 first, so it
answers for the same float64 input the fast map sees.
"""

from __future__ import annotations

import mpmath as mp
import numpy as np

from tumbler_ode.core import model
from tumbler_ode.core.protocol import Protocol

__all__ = ["rotate", "period_map"]


def _rotate_plane(u, y, w, eps, theta):
    pi = mp.pi
    L2 = max(1 - w * w, mp.mpf(0))
    d = eps * mp.sqrt(max(L2 - u * u, mp.mpf(0)))
    layer = y > -d
    if layer:
        r = mp.sqrt(u * u + ((y + d) / eps) ** 2)
        rho = mp.sqrt(r * r * (1 - eps**2) + eps**2 * L2)
    else:
        rho = mp.sqrt(u * u + y * y)
        r = mp.sqrt(max((rho**2 - eps**2 * L2) / (1 - eps**2), mp.mpf(0)))
    r = min(r, mp.sqrt(L2))
    if rho == 0:
        return u, y
    d_r = eps * mp.sqrt(max(L2 - r * r, mp.mpf(0)))
    beta = mp.asin(min(d_r / rho, mp.mpf(1)))
    if layer:
        ratio = max(min(u / r, mp.mpf(1)), mp.mpf(-1)) if r > 0 else mp.mpf(0)
        s = eps * (mp.asin(ratio) + pi / 2)
    else:
        phi = mp.atan2(y, u)
        if phi > 0:
            phi -= 2 * pi
        s = eps * pi - beta - phi
    T = eps * pi + 2 * mp.asin(min(r / rho, mp.mpf(1)))
    s1 = mp.fmod(s + theta, T)
    if s1 < 0:
        s1 += T
    if s1 < eps * pi:
        psi = s1 / eps - pi / 2
        u1 = r * mp.sin(psi)
        y1 = eps * (r * mp.cos(psi) - mp.sqrt(max(L2 - u1 * u1, mp.mpf(0))))
    else:
        phi = -beta - (s1 - eps * pi)
        u1, y1 = rho * mp.cos(phi), rho * mp.sin(phi)
    return u1, y1


def _rotate_mp(x, y, z, axis: str, e, th):
    """One rotation of the point `(x, y, z)` (mpf) about `axis` by `th`, layer depth `e`."""
    if axis == "z":
        x, y = _rotate_plane(x, y, z, e, th)
    else:
        z, y = _rotate_plane(z, y, x, e, th)
    return x, y, z


def rotate(points, axis: str, eps, theta, dps: int = 50):
    """Rotate points (array `(n, 3)` or `(3,)`) about `axis` at `dps` digits.

    **Returns:** float64 NumPy array of the same shape (the high-precision result rounded).
    """
    pts = np.asarray(points, dtype=np.float64)
    flat = pts.reshape(-1, 3)
    out = np.empty_like(flat)
    with mp.workdps(dps):
        e, th = mp.mpf(float(eps)), mp.mpf(float(theta))
        for i, (x, y, z) in enumerate(flat):
            x, y, z = _rotate_mp(mp.mpf(float(x)), mp.mpf(float(y)), mp.mpf(float(z)),
                                 axis, e, th)
            out[i] = (float(x), float(y), float(z))
    return out.reshape(pts.shape)


def period_map(points, protocol: Protocol, periods: int = 1, dps: int = 50) -> np.ndarray:
    """`periods` blinking periods of `protocol` (its rotations in its `order`) at `dps`
    digits, carrying full precision between rotations (no rounding to float64 until the
    end). Raises `ValueError` for points outside the tumbler, a protocol that is not one
    of real scalars, or a `periods` that is not a whole number `>= 0`.

    **Returns:** float64 NumPy array of the shape of `points`.
    """
    if not isinstance(protocol, Protocol):
        raise TypeError(f"protocol must be a tumbler_ode.Protocol, got "
                        f"{type(protocol).__name__}")
    protocol.check_scalar()
    periods = model.check_int(periods, "periods", 0)
    pts = np.asarray(model.check_points(points), dtype=np.float64)
    flat = pts.reshape(-1, 3)
    out = np.empty_like(flat)
    with mp.workdps(dps):
        steps = [(axis, mp.mpf(float(e)), mp.mpf(float(th))) for axis, e, th in protocol.steps()]
        for i, (x, y, z) in enumerate(flat):
            x, y, z = mp.mpf(float(x)), mp.mpf(float(y)), mp.mpf(float(z))
            for _ in range(periods):
                for axis, e, th in steps:
                    x, y, z = _rotate_mp(x, y, z, axis, e, th)
            out[i] = (float(x), float(y), float(z))
    return out.reshape(pts.shape)
