"""The catalogue of hard places: samples of the model's degenerate and ill-conditioned points.

Tests, the validation suite and users draw from one catalogue. Every sampler returns
float64 points `(n, 3)` in `(x, y, z)`, inside the half ball, for the rotation about `axis`
(the plane coordinates `(u, y, w)` of `tumbler_ode.core.model.to_plane`; for `"x"` the `u` and
`w` columns are exchanged), drawn from a seeded `numpy.random.Generator`.

Categories (`CATEGORIES`, see docs/MODEL.md, "Degenerate places"):

- `"free surface"`: exactly on `y = 0`, `|u| < L`: the outermost layer streamline
  `r = L`, which reaches the wall corner `(L, 0)`. The forward solution is unique (the
  corner lies on `y = -delta` and belongs to the bulk); the layer field is not Lipschitz
  at the corner, so the crossing time is square-root conditioned.
- `"layer ends"`: in the layer at `u = +-L (1 - g)`, `g` log-uniform in `[1e-12, 1e-2]`,
  `y = -t delta`, `t` uniform in `[0, 1)`: the layer's thin ends at the wall.
- `"near wall"`: anywhere on orbits with `1 - r/L` log-uniform in `[1e-12, 1e-2]`.
- `"wall circle"`: the outermost bulk circle `rho = L` (`r = L`), with its two corners.
- `"orbit centre"`: `(0, -eps L)`, the stagnation point of the layer field on the
  boundary, and points up to `1e-3 L` from it.
- `"grazing"`: orbits with `rho = eps L (1 + q)`, `q` log-uniform in `[1e-12, 1e-2]`, whose
  bulk arc grazes the boundary (nearly tangential crossings).
- `"poles"`: cross-sections with `1 - |w|` log-uniform in `[1e-15, 1e-3]` and the poles
  `w = +-1` themselves (`L -> 0`).
- `"random"`: uniform in volume in the half ball.

`WELL_POSED` lists the categories where the forward solution is unique and the field is
Lipschitz along it except at isolated corner arrivals (an integrator should not fail
there); at `DEGENERATE` places failures are allowed, but only flagged.
"""

from __future__ import annotations

import numpy as np

from tumbler_ode.core import exact, model

__all__ = ["CATEGORIES", "WELL_POSED", "DEGENERATE", "sample", "samples", "fixed"]

CATEGORIES = ("free surface", "layer ends", "near wall", "wall circle", "orbit centre",
              "grazing", "poles", "random")
WELL_POSED = ("free surface", "layer ends", "near wall", "poles", "random")
DEGENERATE = ("wall circle", "orbit centre", "grazing")


def _cross_sections(n, rng, w_max=0.98):
    w = rng.uniform(-w_max, w_max, n)
    return w, np.sqrt(1.0 - w * w)


def _log_uniform(n, rng, lo, hi):
    return 10.0 ** rng.uniform(np.log10(lo), np.log10(hi), n)


def _on_orbits(r_over_L, w, eps, rng):
    """Points at a uniformly random phase of the orbits with labels `r = L * r_over_L`
    (the exact solution's own parametrisation, so each point is exactly on its orbit up to
    rounding). `1 - r_over_L` is passed separately to keep the gap accurate."""
    one_minus_q, q = r_over_L
    L = np.sqrt(1.0 - w * w)
    r = L * one_minus_q
    gap = L * L * q * (2.0 - q)  # L^2 - r^2 without cancellation
    e2 = eps * eps
    rho = np.sqrt(r * r * (1.0 - e2) + e2 * L * L)
    beta = np.arctan2(eps * np.sqrt(gap), r)
    period = eps * np.pi + np.pi - 2.0 * beta
    s = rng.uniform(0.0, 1.0, len(w)) * period
    o = exact.Orbit(layer=None, r=r, rho=rho, beta=beta, s=s, period=period, L=L, gap=gap)
    u, y = exact.orbit_position(o, s, w, eps)
    return np.asarray(u), np.minimum(np.asarray(y), 0.0)


def _plane(n, category, eps, rng):
    if category == "random":
        p = model.random_points(n, int(rng.integers(1 << 31)))
        return p[:, 0], p[:, 1], p[:, 2]
    if category == "free surface":
        w, L = _cross_sections(n, rng)
        return L * rng.uniform(-1.0, 1.0, n) * (1.0 - 1e-15), np.zeros(n), w
    if category == "layer ends":
        w, L = _cross_sections(n, rng)
        g = _log_uniform(n, rng, 1e-12, 1e-2)
        u = rng.choice([-1.0, 1.0], n) * L * (1.0 - g)
        d = np.asarray(model.delta_plane(u, w, eps))
        return u, -rng.uniform(0.0, 1.0, n) * d, w
    if category == "near wall":
        w, _ = _cross_sections(n, rng)
        q = _log_uniform(n, rng, 1e-12, 1e-2)
        u, y = _on_orbits((1.0 - q, q), w, eps, rng)
        return u, y, w
    if category == "wall circle":
        w, L = _cross_sections(n, rng)
        phi = -rng.uniform(0.0, np.pi, n)
        phi[: max(1, n // 20)] = 0.0  # the exit corner (L, 0)
        phi[max(1, n // 20): max(2, n // 10)] = -np.pi  # the entry corner (-L, 0)
        return L * np.cos(phi), np.minimum(L * np.sin(phi), 0.0), w
    if category == "orbit centre":
        w, L = _cross_sections(n, rng)
        k = rng.uniform(0, 1, n) < 0.5  # half exactly at the centre, half 1e-12..1e-3 off
        off = _log_uniform(n, rng, 1e-12, 1e-3) * L
        ang = rng.uniform(0.0, 2.0 * np.pi, n)
        u = np.where(k, 0.0, off * np.cos(ang))
        y = np.where(k, -eps * L, -eps * L + off * np.sin(ang))
        return u, np.minimum(y, 0.0), w
    if category == "grazing":
        w, L = _cross_sections(n, rng)
        q = _log_uniform(n, rng, 1e-12, 1e-2)
        rho = eps * L * (1.0 + q)
        r2 = (rho * rho - eps * eps * L * L) / (1.0 - eps * eps)
        r_over_L = np.sqrt(r2) / L
        u, y = _on_orbits((r_over_L, 1.0 - r_over_L), w, eps, rng)
        return u, y, w
    if category == "poles":
        q = _log_uniform(n, rng, 1e-15, 1e-3)
        q[: max(1, n // 10)] = 0.0
        w = rng.choice([-1.0, 1.0], n) * (1.0 - q)
        L = np.sqrt(np.maximum(1.0 - w * w, 0.0))
        rho = L * np.sqrt(rng.uniform(0.0, 1.0, n)) * (1.0 - 1e-12)
        phi = -rng.uniform(0.0, np.pi, n)
        return rho * np.cos(phi), np.minimum(rho * np.sin(phi), 0.0), w
    raise ValueError(f"unknown hard-place category {category!r}: expected one of {CATEGORIES}")


def sample(category: str, n: int, eps: float, axis: str = "z", seed: int = 0) -> np.ndarray:
    """`n` points of one hard-place `category` for the rotation about `axis` with layer
    depth `eps`.

    **Arguments:**

    - `category`: one of `CATEGORIES`.
    - `n`: number of points, a whole number `>= 1`.
    - `eps`: layer depth parameter in `(0, 1)` (it places the boundary and the orbits).
    - `axis`: `"z"` or `"x"`.
    - `seed`: seed of the random generator.

    **Returns:** float64 array `(n, 3)` in `(x, y, z)`, inside the half ball.
    """
    model.check_axis(axis)
    model.check_eps(eps)
    n = model.check_periods(n, 1, "n")
    rng = np.random.default_rng([seed, CATEGORIES.index(category) if category in CATEGORIES
                                 else 99])
    u, y, w = _plane(n, category, float(eps), rng)
    p = np.stack([u, y, w], axis=-1).astype(np.float64)
    if axis == "x":
        p = p[:, [2, 1, 0]]
    # keep rounding inside the ball: scale the (u, y) part if |p| > 1 by a rounding error
    r = np.linalg.norm(p, axis=-1)
    over = r > 1.0
    if over.any():
        k = 2 if axis == "z" else 0
        inplane = [i for i in range(3) if i != k]
        lw = np.sqrt(np.maximum(1.0 - p[over, k] ** 2, 0.0))
        rin = np.linalg.norm(p[over][:, inplane], axis=-1)
        fac = np.where(rin > 0, np.minimum(1.0, lw / np.where(rin > 0, rin, 1.0)), 1.0)
        for i in inplane:
            p[over, i] *= fac
    return p


def samples(n: int, eps: float, axis: str = "z", seed: int = 0,
            categories=CATEGORIES) -> dict[str, np.ndarray]:
    """`{category: sample(category, n, eps, axis, seed)}` for several categories."""
    return {c: sample(c, n, eps, axis, seed) for c in categories}


def fixed(eps: float, axis: str = "z") -> dict[str, np.ndarray]:
    """Fixed (deterministic) points at the model's singular and degenerate places for the
    rotation about `axis`, by category (the hard-case validation's set; `sample` draws
    random points from the categories of `CATEGORIES`).

    Categories (MODEL.md, "Singular and degenerate places"): `"layer ends"` (the layer's
    ends at the wall, `delta -> 0`, on `y = 0` and just below), `"poles"` (`L -> 0`: the
    rotation axis through the wall, and points a hair from it), `"orbit centre"`
    (`(0, -eps L)`, `r = 0`), `"on y=-delta"` (exactly on the layer/bulk boundary, float64
    rounding of `-delta`), `"on y=0"` (the free surface), `"grazing orbit"` (bulk orbits
    with `rho` just above `eps*L`, the innermost orbit, which touches the layer at one
    point), `"near boundary"` (a relative `1e-12` on either side of `y = -delta`) and
    `"wall circle"` (the outermost orbit `rho = L`). Each at several cross-sections `w`.

    **Returns:** `{category: points (n, 3)}` in `(x, y, z)` (plane `(u, y, w)` for the
    z-rotation; `u` and `w` exchanged for the x-rotation), all inside the tumbler.
    """
    w = np.array([0.0, 0.3, -0.7, 0.95])
    L = np.sqrt(1 - w**2)
    c = {}
    c["layer ends"] = np.concatenate(
        [np.stack([s * L * (1 - 1e-15), 0.0 * L, w], -1) for s in (-1, 1)]
        + [np.stack([s * L * (1 - 1e-9), -1e-6 * L, w], -1) for s in (-1, 1)]
    )
    # (a hair from the pole the cross-section radius is L ~ sqrt(2 (1 - |w|)): the points
    # stay inside it, u^2 + y^2 < L^2, also after rounding)
    c["poles"] = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1e-9, -1e-9, 1 - 1e-15],
                           [-1e-7, -1e-8, -(1 - 1e-14)]])
    c["orbit centre"] = np.stack([0 * w, -eps * L, w], -1)
    # (u = 0 on y = -delta is the orbit centre, a category of its own)
    u = np.array([-0.6, -0.2, 0.3, 0.55])[:, None] * L[None, :]
    ww = np.broadcast_to(w, u.shape)
    d = np.asarray(model.delta_plane(u, ww, eps))  # the model's own layer depth: exactly on it
    c["on y=-delta"] = np.stack([u, -d, ww], -1).reshape(-1, 3)
    c["near boundary"] = np.concatenate([
        np.stack([u, -d * (1 + 1e-12), ww], -1).reshape(-1, 3),
        np.stack([u, -d * (1 - 1e-12), ww], -1).reshape(-1, 3),
    ])
    c["on y=0"] = np.stack([u, 0 * u, ww], -1).reshape(-1, 3)
    ang = np.array([-0.5, -1.5, -2.5])[:, None]
    rho = eps * L[None, :] * (1 + np.array([1e-12, 1e-6, 1e-3])[:, None])
    g = np.stack([0.0 * rho, -rho, np.broadcast_to(w, rho.shape)], -1)
    # rho just above eps*L on the axis of the orbit (u = 0, the only bulk point of the
    # innermost circle) and rotated slightly along the circle
    tilt = np.stack([rho * np.sin(1e-3 * ang), -rho * np.cos(1e-3 * ang),
                     np.broadcast_to(w, rho.shape)], -1)
    c["grazing orbit"] = np.concatenate([g.reshape(-1, 3), tilt.reshape(-1, 3)])
    c["wall circle"] = np.stack([L * np.cos(-2.0), L * np.sin(-2.0), w], -1)
    out = {}
    for k, v in c.items():
        v = np.asarray(v, dtype=np.float64)
        out[k] = v if axis == "z" else v[:, [2, 1, 0]]
    return out
