"""Stable and unstable manifolds of hyperbolic periodic points of the map on a shell.

For a hyperbolic period-`k` point `p` of the period map on shell `Rbar` (symmetric
protocol), with the 2x2 tangent-space Jacobian `M` of `P^k` (see
`tumbler_ode.analysis.periodic_orbits`) and its eigenvalue `lam` (`|lam| > 1`, unstable;
`|lam| < 1`, stable) with eigenvector `v` (in R^3, tangent to the shell):

- the map that grows the manifold is `F = P^(k m)` for the unstable manifold and
  `F = P^(-k m)` (the exact inverse, `periodic_orbits.inverse_period_map`) for the stable
  one, with `m = 2` when `lam < 0` (a reflection-hyperbolic point flips the two branches
  every iteration) and `m = 1` otherwise; `Lam = |lam|^m` (or `|lam|^(-m)`) `> 1`;
- a branch (`side = +1` or `-1`) is the image of one curve parameter `t >= 0`:

      W(t) = F^n(p + side s0 Lam^sigma v),   n = floor(t),  sigma = t - n,

  the linear approximation on the fundamental domain `[s0, Lam s0]` (error `O(s0^2)`)
  pushed forward `n` times. `W` is continuous and monotone along the branch, so **point
  insertion** is refinement in `t`: a new point is computed from the fundamental domain,
  never interpolated between computed points (the approach of Hobson, J. Comput. Phys.
  104, 14 (1993), and of Krauskopf & Osinga, J. Comput. Phys. 146, 404 (1998), for maps).
  Points are inserted until consecutive points are at most `max_spacing` apart (Euclidean
  distance in R^3) and consecutive segments turn by at most `max_angle` (when they are
  longer than `min_spacing`); the branch is grown level by level until its length reaches
  `arclength`.
- `s0 = 1e-4 / Lam` keeps the fundamental domain within `1e-4` of `p`, so the linear
  approximation is good to about `1e-8`, and errors across the manifold shrink as it is
  grown (for `W^u` the transverse direction is the contracting one). Errors across the
  *shell* do not shrink (the shell label is invariant, the neutral direction): the tangent
  line leaves the shell by `s^2 / (2 Rbar)`, so each fundamental-domain point is put back
  onto the shell (`shells.onto_shell`) and the branch stays on it to round-off (6.7e-16 at
  arclength 0.3, against 6.7e-9 without).

`homoclinic_points` finds crossings of an unstable and a stable branch (segments crossing
in the Lambert disk of the bulk zone, `plotting.lambert_projection`'s coordinates), and
refines each by Newton's method on the curve parameters `(t_u, t_s)`: at a refined crossing
`W^u(t_u) = W^s(t_s)` to round-off, so the point goes to `p` under both `F_u^(-n_u)` and
`F_s^(-n_s)`, the check that it is homoclinic.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from tumbler_ode.analysis import periodic_orbits as po
from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol

__all__ = [
    "Manifold",
    "HomoclinicPoint",
    "manifold",
    "manifold_points",
    "homoclinic_points",
    "lambert",
]


class Manifold(NamedTuple):
    """One branch of a stable or unstable manifold.

    - `kind`: `"unstable"` or `"stable"`; `side`: `+1` or `-1` (the branch);
    - `t` `(n,)`: curve parameters of the points; `points` `(n, 3)`: `W(t)`;
    - `arclength`: the branch's length (sum of the chord lengths);
    - `base`: `(3,)` the periodic point; `direction`: `(3,)` the unit eigenvector;
    - `eigenvalue`: of `P^k` along `direction`; `multiplier`: `Lam > 1` of the growing map;
    - `steps`: periods per application of the growing map (`k m`, negative for the stable
      manifold); `s0`: the start of the fundamental domain;
    - `max_spacing`: the largest distance between consecutive points (`<=` the requested
      one unless refinement hit `t` round-off, see `unresolved`);
    - `unresolved`: number of intervals that could not be refined further;
    - `rbar`, `protocol`.
    """

    kind: str
    side: int
    t: np.ndarray
    points: np.ndarray
    arclength: float
    base: np.ndarray
    direction: np.ndarray
    eigenvalue: float
    multiplier: float
    steps: int
    s0: float
    max_spacing: float
    unresolved: int
    rbar: float
    protocol: Protocol


class HomoclinicPoint(NamedTuple):
    """A refined crossing of an unstable and a stable branch of the same periodic point.

    - `point` `(3,)`; `t_u`, `t_s`: its curve parameters on the two branches;
    - `gap`: `|W^u(t_u) - W^s(t_s)|` after refinement;
    - `angle`: the angle between the two branches there (radians; transversal if > 0);
    - `forward`, `backward`: `|F_s^(-n_s)(point) - p|`, `|F_u^(-n_u)(point) - p|` with
      `n = floor(t) + 1`: distances to `p` after running the point back down both branches
      (both ~ `s0`: the point lies on both manifolds).
    """

    point: np.ndarray
    t_u: float
    t_s: float
    gap: float
    angle: float
    forward: float
    backward: float


def lambert(points, rbar):
    """Lambert equal-area disk coordinates about the bottom pole (as
    `plotting.lambert_projection`; JAX, traceable): `(..., 3) -> (..., 2)` `(X, Z)`."""
    p = jnp.asarray(points)
    rho = jnp.sqrt(jnp.maximum(2.0 * rbar * (rbar + p[..., 1]), 0.0))
    phi = jnp.arctan2(p[..., 0], p[..., 2])
    return jnp.stack((rho * jnp.sin(phi), rho * jnp.cos(phi)), axis=-1)


def _apply(q, protocol, steps):
    """`P^steps` for `steps >= 0`, the inverse `P^(-steps)` for `steps < 0` (traced)."""
    fwd = exact.period_map_unchecked(q, protocol, jnp.maximum(steps, 0))
    return jnp.where(steps >= 0, fwd,
                     po.inverse_period_map_unchecked(fwd, protocol, jnp.maximum(-steps, 0)))


_apply_jit = jax.jit(_apply)


def _w_one(t, base, v, s0, lam, steps, protocol, rbar):
    n = jnp.floor(t)
    sigma = t - n
    # the tangent line leaves the shell by ~ s^2 / (2 rbar) (7e-9 at s = 1e-4 on rbar 0.7),
    # and the map keeps that offset (the shell label is invariant): back onto the shell
    x0 = shells.onto_shell(base + s0 * lam ** sigma * v, rbar, protocol.eps_z)
    return _apply(x0, protocol, (n * steps).astype(jnp.int64))


@jax.jit
def _w_batch(t, base, v, s0, lam, steps, protocol, rbar):
    return jax.vmap(lambda a: _w_one(a, base, v, s0, lam, steps, protocol, rbar))(t)


#: Points per evaluation batch (a fixed size: one compilation).
_CHUNK = 256


def _eval(t, spec):
    t = np.asarray(t, dtype=np.float64)
    out = []
    for i in range(0, len(t), _CHUNK):
        c = t[i:i + _CHUNK]
        tp = np.concatenate([c, np.zeros(_CHUNK - len(c))])
        out.append(np.asarray(_w_batch(jnp.asarray(tp), *spec))[:len(c)])
    return np.concatenate(out) if out else np.zeros((0, 3))


def _eigen(q, rbar, protocol, k):
    """Unstable and stable eigen-pairs `(lam, v3)` of the tangent Jacobian of `P^k` at `q`."""
    eps = float(protocol.eps)
    p = exact.f64_protocol(protocol)
    M = np.asarray(po.tangent_jacobian_unchecked(jnp.asarray(q), p, k))
    E = np.asarray(shells.tangent_frame(jnp.asarray(q), eps))
    w, V = np.linalg.eig(M)
    if np.any(np.abs(np.imag(w)) > 0) or not np.all(np.isfinite(w)):
        raise ValueError(f"the period-{k} point is not hyperbolic (trace {np.trace(M):.6g}); "
                         "manifolds need |trace| > 2")
    w, V = np.real(w), np.real(V)
    iu = int(np.argmax(np.abs(w)))
    out = []
    for i in (iu, 1 - iu):
        v = E @ V[:, i]
        out.append((float(w[i]), v / np.linalg.norm(v)))
    return out, float(np.trace(M))


def manifold(point, rbar, protocol: Protocol, period: int = 1, kind: str = "unstable",
             side: int = 1, arclength: float = 1.0, *, max_spacing: float = 0.01,
             min_spacing: float = 1e-4, max_angle: float = 0.3, n_initial: int = 16,
             max_points: int = 40000, max_levels: int = 200) -> Manifold:
    """Grow one branch of the stable or unstable manifold of a hyperbolic periodic point.

    **Arguments:**

    - `point`: `(3,)`, the period-`period` point (e.g. `PeriodicOrbit.points[0]`).
    - `rbar`, `protocol`: the shell and a symmetric `Protocol`.
    - `period`: its period `k`.
    - `kind`: `"unstable"` or `"stable"`; `side`: `+1` or `-1` (which branch).
    - `arclength`: the length to grow the branch to.
    - `max_spacing`, `min_spacing`, `max_angle`: the point-insertion criteria (module
      docstring); `n_initial`: points per level before refinement.
    - `max_points`, `max_levels`: limits (the branch stops early at either).

    **Returns:** a `Manifold` (NumPy), its points in order along the branch.
    """
    shells.check_shell_protocol(rbar, protocol)
    q = model.check_point(point, "point")
    k = model.check_int(period, "period", 1)
    if kind not in ("unstable", "stable"):
        raise ValueError(f"kind must be 'unstable' or 'stable', got {kind!r}")
    if side not in (1, -1):
        raise ValueError(f"side must be +1 or -1, got {side!r}")
    arclength = model.check_positive(arclength, "arclength")
    max_spacing = model.check_positive(max_spacing, "max_spacing")
    min_spacing = model.check_positive(min_spacing, "min_spacing")
    max_angle = model.check_positive(max_angle, "max_angle")
    n_initial = model.check_int(n_initial, "n_initial", 2)
    res = po.periodic_residual(q, exact.f64_protocol(protocol), k)
    if not res <= 1e-9:
        raise ValueError(f"point is not a period-{k} point (|P^k(p) - p| = {res:.3g}): use "
                         "periodic_orbits.shell_newton first")
    (lu, vu), (ls, vs) = _eigen(q, rbar, protocol, k)[0]
    lam, v = (lu, vu) if kind == "unstable" else (ls, vs)
    m = 2 if lam < 0 else 1
    Lam = abs(lam) ** m if kind == "unstable" else abs(lam) ** (-m)
    steps = k * m * (1 if kind == "unstable" else -1)
    s0 = 1e-4 / Lam
    spec = (jnp.asarray(q), jnp.asarray(side * v), jnp.float64(s0), jnp.float64(Lam),
            jnp.int64(steps), exact.f64_protocol(protocol), jnp.float64(rbar))
    ts = [np.array([0.0])]
    pts = [_eval(ts[0], spec)]
    length = 0.0
    unresolved = 0
    for level in range(max_levels):
        t = level + np.linspace(0.0, 1.0, n_initial + 1)[1:]
        t = np.concatenate([[ts[-1][-1]], t])
        P = np.concatenate([pts[-1][-1:], _eval(t[1:], spec)])
        t, P, bad = _refine(t, P, spec, max_spacing, min_spacing, max_angle, max_points)
        unresolved += bad
        d = np.linalg.norm(np.diff(P, axis=0), axis=1)
        cum = length + np.cumsum(d)
        if cum[-1] >= arclength:
            j = int(np.searchsorted(cum, arclength)) + 1
            ts.append(t[1:j + 1])
            pts.append(P[1:j + 1])
            length = float(cum[j - 1])
            break
        ts.append(t[1:])
        pts.append(P[1:])
        length = float(cum[-1])
        if sum(len(a) for a in ts) >= max_points:
            break
    T = np.concatenate(ts)
    W = np.concatenate(pts)
    dmax = float(np.max(np.linalg.norm(np.diff(W, axis=0), axis=1))) if len(W) > 1 else 0.0
    return Manifold(kind, side, T, W, length, q, v, lam, Lam, steps, s0, dmax, unresolved,
                    float(rbar), protocol)


def _refine(t, P, spec, dmax, dmin, amax, max_points):
    """Insert points (midpoints in `t`) until the spacing and angle criteria hold."""
    bad_total = 0
    for _ in range(60):
        seg = np.diff(P, axis=0)
        d = np.linalg.norm(seg, axis=1)
        need = d > dmax
        if len(seg) > 1:
            cosang = np.sum(seg[1:] * seg[:-1], axis=1) / np.maximum(d[1:] * d[:-1], 1e-300)
            turn = (np.arccos(np.clip(cosang, -1.0, 1.0)) > amax) & (d[1:] > dmin) & \
                (d[:-1] > dmin)
            need[1:] |= turn
            need[:-1] |= turn
        dt = np.diff(t)
        stuck = need & (dt < 1e-12)
        need &= ~stuck
        if not need.any() or len(t) + need.sum() > max_points:
            bad_total = int(stuck.sum())
            break
        tm = 0.5 * (t[:-1] + t[1:])[need]
        Pm = _eval(tm, spec)
        t = np.concatenate([t, tm])
        P = np.concatenate([P, Pm])
        o = np.argsort(t, kind="stable")
        t, P = t[o], P[o]
    return t, P, bad_total


def manifold_points(m: Manifold, t) -> np.ndarray:
    """Points `W(t)` of a branch at curve parameters `t` (array), computed from the
    fundamental domain (not interpolated)."""
    if not isinstance(m, Manifold):
        raise ValueError(f"m must be a Manifold, got {type(m).__name__}")
    return _eval(np.atleast_1d(np.asarray(t, dtype=np.float64)), _spec(m))


def _spec(m: Manifold):
    return (jnp.asarray(m.base), jnp.asarray(m.side * m.direction), jnp.float64(m.s0),
            jnp.float64(m.multiplier), jnp.int64(m.steps), exact.f64_protocol(m.protocol),
            jnp.float64(m.rbar))


def _crossings(A, B):
    """Index pairs `(i, j, a, b)` where segment `A[i:i+2]` crosses `B[j:j+2]` (2-D; NaN
    rows break the polylines), `a`, `b` the fractions along each segment."""
    ma = np.all(np.isfinite(A[:-1]) & np.isfinite(A[1:]), axis=1)
    mb = np.all(np.isfinite(B[:-1]) & np.isfinite(B[1:]), axis=1)
    ia, ib = np.nonzero(ma)[0], np.nonzero(mb)[0]
    if not len(ia) or not len(ib):
        return []
    ca = 0.5 * (A[ia] + A[ia + 1])
    cb = 0.5 * (B[ib] + B[ib + 1])
    la = np.linalg.norm(A[ia + 1] - A[ia], axis=1)
    lb = np.linalg.norm(B[ib + 1] - B[ib], axis=1)
    tree = cKDTree(cb)
    out = []
    for n, i in enumerate(ia):
        for jn in tree.query_ball_point(ca[n], 0.5 * (la[n] + lb.max()) + 1e-12):
            j = ib[jn]
            p, r = A[i], A[i + 1] - A[i]
            q, s = B[j], B[j + 1] - B[j]
            den = r[0] * s[1] - r[1] * s[0]
            if den == 0:
                continue
            a = ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / den
            b = ((q[0] - p[0]) * r[1] - (q[1] - p[1]) * r[0]) / den
            if 0 <= a < 1 and 0 <= b < 1:
                out.append((int(i), int(j), float(a), float(b)))
    return out


def _disk(m: Manifold) -> np.ndarray:
    """Lambert coordinates of a branch, NaN where the point is in the layer cap."""
    eps = float(m.protocol.eps)
    X = np.array(lambert(m.points, m.rbar))
    cap = m.points[:, 1] > float(shells.y_c(m.rbar, eps))
    X[cap] = np.nan
    return X


def _np_lambert(p, rbar):
    rho = np.sqrt(np.maximum(2.0 * rbar * (rbar + p[..., 1]), 0.0))
    phi = np.arctan2(p[..., 0], p[..., 2])
    return np.stack((rho * np.sin(phi), rho * np.cos(phi)), axis=-1)


#: Step in the curve parameter of the central differences of the crossing refinement.
_DT = 1e-6


def _gap(tt, su, ss, rbar):
    """Lambert-disk gap `W^u(t_u) - W^s(t_s)`, its 2x2 Jacobian in `(t_u, t_s)` (central
    differences in `t`, error ~ `_DT^2`), the two points and the two curve tangents; all
    from the compiled batch evaluation of `W` (one call per branch)."""
    h = np.array([0.0, _DT, -_DT])
    pu = _eval(tt[0] + h, su)
    ps = _eval(tt[1] + h, ss)
    lu, ls = _np_lambert(pu, rbar), _np_lambert(ps, rbar)
    g = lu[0] - ls[0]
    D = np.stack(((lu[1] - lu[2]) / (2 * _DT), -(ls[1] - ls[2]) / (2 * _DT)), axis=1)
    return g, D, pu[0], ps[0], (pu[1] - pu[2]), (ps[1] - ps[2])


def homoclinic_points(unstable: Manifold, stable: Manifold, max_points: int = 10,
                      skip: float = 1e-6) -> list[HomoclinicPoint]:
    """Crossings of an unstable and a stable branch of the same periodic point, refined.

    The polylines are intersected in the Lambert disk (bulk-zone points only); each crossing
    is refined by Newton's method on `(t_u, t_s)` for `W^u(t_u) = W^s(t_s)` in the disk
    coordinates (Jacobian by central differences in `t`; within the levels `floor(t)` of
    the crossing segments). The gap left (~1e-10 at 4 levels of a multiplier ~45) is the
    round-off of `F^n` amplified along the curve, not a convergence failure. Crossings closer
    than `skip` to the periodic point are left out.

    **Returns:** up to `max_points` `HomoclinicPoint`, in order of `t_u + t_s` (the primary
    ones first).
    """
    for name, m, want in (("unstable", unstable, "unstable"), ("stable", stable, "stable")):
        if not isinstance(m, Manifold) or m.kind != want:
            raise ValueError(f"{name} must be a Manifold of kind {want!r}")
    if not np.allclose(unstable.base, stable.base, atol=1e-9):
        raise ValueError("unstable and stable must be branches of the same periodic point")
    A, B = _disk(unstable), _disk(stable)
    cands = _crossings(A, B)
    su, ss = _spec(unstable), _spec(stable)
    rb = float(unstable.rbar)
    found: list[HomoclinicPoint] = []
    cands.sort(key=lambda c: unstable.t[c[0]] + stable.t[c[1]])
    for i, j, a, b in cands:
        tu = unstable.t[i] + a * (unstable.t[i + 1] - unstable.t[i])
        ts = stable.t[j] + b * (stable.t[j + 1] - stable.t[j])
        if np.linalg.norm(unstable.points[i] - unstable.base) < skip:
            continue
        lo_u, lo_s = math.floor(unstable.t[i]), math.floor(stable.t[j])
        tt = np.array([tu, ts])
        for _ in range(12):
            g, D = _gap(tt, su, ss, rb)[:2]
            try:
                step = np.linalg.solve(D, -g)
            except np.linalg.LinAlgError:
                break
            tt = tt + step
            # stay inside the levels of the crossing segments (W is smooth within a level)
            tt[0] = np.clip(tt[0], lo_u, lo_u + 1 - 1e-15) if math.floor(unstable.t[i + 1]) \
                == lo_u else tt[0]
            tt[1] = np.clip(tt[1], lo_s, lo_s + 1 - 1e-15) if math.floor(stable.t[j + 1]) \
                == lo_s else tt[1]
            if np.max(np.abs(step)) < 1e-15:
                break
        _, _, pa, pb, du, ds = _gap(tt, su, ss, rb)
        gap = float(np.linalg.norm(pa - pb))
        if not gap < 1e-8:
            continue
        if any(np.linalg.norm(h.point - pa) < 1e-7 for h in found):
            continue
        c = abs(du @ ds) / (np.linalg.norm(du) * np.linalg.norm(ds))
        angle = float(np.arccos(min(1.0, c)))
        p = exact.f64_protocol(unstable.protocol)
        nu, ns = math.floor(tt[0]) + 1, math.floor(tt[1]) + 1
        back = np.asarray(_apply_jit(jnp.asarray(pa), p, jnp.int64(-unstable.steps * nu)))
        fwd = np.asarray(_apply_jit(jnp.asarray(pa), p, jnp.int64(-stable.steps * ns)))
        found.append(HomoclinicPoint(pa, float(tt[0]), float(tt[1]), gap, angle,
                                     float(np.linalg.norm(fwd - unstable.base)),
                                     float(np.linalg.norm(back - unstable.base))))
        if len(found) >= max_points:
            break
    return found
