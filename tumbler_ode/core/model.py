"""The continuum model: the single home of the model's formulas.

Everything that describes the *physics* of the half-full blinking spherical tumbler lives
here: the flowing-layer depth `delta`, the region test (flowing layer or bulk), the
piecewise velocity field of a rotation about `"z"` or `"x"`, and the domain of the
half-full ball. The exact solution (`tumbler_ode.core.exact`) and the integrators
(`tumbler_ode.integrators.diffrax_ivp`) both build on these functions; neither writes them again.

Conventions (see `docs/MODEL.md`): dimensionless units, tumbler radius 1, free surface
`y = 0`, material in `x^2 + y^2 + z^2 <= 1, y <= 0`. A rotation about `"z"` acts in the
cross-sections `z = const`; a rotation about `"x"` is the same flow with `x` and `z`
exchanged. All formulas are written once, in *plane coordinates* `(u, y, w)`:

- `u`: the in-plane streamwise coordinate (`x` for the z-rotation, `z` for the x-rotation);
- `y`: the vertical coordinate;
- `w`: the coordinate along the rotation axis (`z` for the z-rotation, `x` for the x-rotation),
  which the rotation leaves unchanged.

Functions accept JAX or NumPy arrays (NumPy in, NumPy out: cheap scalar calls for scipy
right-hand sides) and broadcast elementwise, so they work for one point and batch with
`jax.vmap` or plain broadcasting.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from tumbler_ode.guard import COUNT_MAX

__all__ = [
    "AXES",
    "DOMAIN_TOL",
    "to_plane",
    "from_plane",
    "safe_sqrt",
    "half_length_sq",
    "delta",
    "delta_plane",
    "delta_signed_plane",
    "boundary_plane",
    "in_layer",
    "in_layer_plane",
    "velocity",
    "velocity_plane",
    "check_axis",
    "check_eps",
    "check_theta",
    "check_points",
    "check_periods",
    "check_protocol",
    "in_domain",
    "random_points",
]

#: The two rotation axes of the blinking protocol.
AXES = ("z", "x")

#: Points at most this far outside the half ball (in `|p| - 1` or in `y`) are accepted as
#: rounding errors and mapped; farther ones are rejected by `check_points`.
DOMAIN_TOL = 1e-9


# --------------------------------------------------------------------------------------
# Axis bookkeeping
# --------------------------------------------------------------------------------------


def check_axis(axis: str) -> str:
    """Return `axis` if it names a rotation axis (`"z"` or `"x"`), else raise `ValueError`."""
    if axis not in AXES:
        raise ValueError(f"unknown rotation axis {axis!r}: expected one of {AXES}")
    return axis


def to_plane(points, axis: str):
    """Split points of shape `(..., 3)` into plane coordinates `(u, y, w)` for `axis`.

    **Arguments:**

    - `points`: array of shape `(..., 3)` holding `(x, y, z)`.
    - `axis`: `"z"` or `"x"`.

    **Returns:** the tuple `(u, y, w)` of arrays of shape `(...)`: `(x, y, z)` for `"z"`,
    `(z, y, x)` for `"x"`.
    """
    check_axis(axis)
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    return (x, y, z) if axis == "z" else (z, y, x)


def from_plane(u, y, w, axis: str):
    """Inverse of `to_plane`: stack plane coordinates back into `(..., 3)` points."""
    check_axis(axis)
    xp, _ = array_namespace(u, y, w)
    return xp.stack((u, y, w) if axis == "z" else (w, y, u), axis=-1)


# --------------------------------------------------------------------------------------
# Elementary formulas
# --------------------------------------------------------------------------------------


@jax.custom_jvp
def safe_sqrt(a):
    """`sqrt(max(a, 0))`, with derivative 0 (not NaN or inf) where `a <= 0`.

    Used wherever a square root can meet a zero or a rounding-negative argument (the
    layer ends `delta -> 0`, the poles `L -> 0`, the grazing orbit), so that forward-mode
    and reverse-mode derivatives of branches masked out by `jnp.where` stay finite.
    """
    return jnp.sqrt(jnp.maximum(a, 0.0))


@safe_sqrt.defjvp
def _safe_sqrt_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    s = safe_sqrt(a)
    pos = a > 0
    ds = jnp.where(pos, da / (2.0 * jnp.where(pos, s, 1.0)), 0.0)
    return s, ds


def _is_jax(*arrays) -> bool:
    return any(isinstance(a, jax.Array | jax.core.Tracer) for a in arrays)


def array_namespace(*arrays):
    """`(xp, sqrt0)`: NumPy for NumPy/Python inputs (fast scalar calls in scipy loops),
    JAX otherwise; `sqrt0(a) = sqrt(max(a, 0))`."""
    if _is_jax(*arrays):
        return jnp, safe_sqrt
    return np, lambda a: np.sqrt(np.maximum(a, 0.0))


def half_length_sq(w):
    """`L^2 = 1 - w^2`: squared half-length of the cross-section at axial coordinate `w`
    (clamped at 0 for points a rounding error beyond the poles), within 0.75 ulp of the
    exact value for `|w| <= 1` (tests/test_exact_cost.py), in NumPy and in any XLA fusion.

    Why not `1 - w*w`: rounding `w*w` first loses 8 digits of `L^2` at `1 - |w| = 1e-8`
    (the poles, where `L^2` is small and the map is square-root conditioned), and whether
    XLA contracts it into an FMA changes from one fused loop to the next. Here
    `w^2 = p + e` exactly (Dekker's product with Veltkamp's split: the products of the
    26-bit halves are exact, FMA or not), then `(1 - p) - e`, where `1 - p` is exact for
    `p >= 1/2` (Sterbenz) and `e` is below an ulp of `p`. Cost: 10 flops."""
    xp, _ = array_namespace(w)
    c = 134217729.0 * w  # 2^27 + 1
    hi = c - (c - w)
    lo = w - hi
    p = w * w
    e = ((hi * hi - p) + 2.0 * hi * lo) + lo * lo
    return xp.maximum((1.0 - p) - e, 0.0)


def delta_plane(u, w, eps):
    """Layer depth in plane coordinates: `delta = eps * sqrt(L^2 - u^2)`, `L^2 = 1 - w^2`."""
    _, sqrt0 = array_namespace(u, w, eps)
    return eps * sqrt0(half_length_sq(w) - u * u)


def delta(points, axis: str, eps):
    """Depth of the flowing layer below the free surface at the points' positions.

    **Arguments:**

    - `points`: array of shape `(..., 3)`.
    - `axis`: `"z"` (then `delta_z = eps*sqrt(1 - x^2 - z^2)`) or `"x"` (the same function:
      the two depths differ only through `eps`).
    - `eps`: layer depth parameter in `(0, 1)`.

    **Returns:** array of shape `(...)`.
    """
    u, _, w = to_plane(points, axis)
    return delta_plane(u, w, eps)


def delta_signed_plane(u, w, eps):
    """The layer depth continued past the wall with a signed square root:
    `eps * sign(a) * sqrt(|a|)`, `a = L^2 - u^2`.

    Equal to `delta_plane` inside the cross-section (`|u| <= L`) and negative past the wall
    (`|u| > L`), where `delta_plane` is clamped at 0. Only the integrators use it, and only
    for where a solver step or stage lands past the wall: there the boundary function
    `boundary_plane = y + delta_signed_plane` is negative for every `y <= 0`, so a layer
    step that overshoots the wall ends the layer passage instead of standing still at
    `delta = 0` (see `velocity_plane(..., continued=True)`). It is monotone in `u` on each
    side of the axis and the boundary function is monotone (linear) in `y`: there is no
    second zero that a step could jump over.
    """
    xp, _ = array_namespace(u, w, eps)
    a = half_length_sq(w) - u * u
    return eps * xp.sign(a) * xp.sqrt(xp.abs(a))


def boundary_plane(u, y, w, eps):
    """The boundary function `g = y + delta_signed_plane(u, w, eps)` of the flowing layer.

    `g > 0` in the flowing layer, `g <= 0` in the bulk (points with `g = 0`, on the
    boundary `y = -delta`, belong to the bulk; so do the wall corners `(+-L, 0)`, where
    `delta = 0`), and `g < 0` past the wall for `y <= 0`. The event-located integrators
    stop each region's solve where `g` changes sign.
    """
    return y + delta_signed_plane(u, w, eps)


def in_layer_plane(u, y, w, eps):
    """Region test in plane coordinates: `True` in the flowing layer `y > -delta`."""
    return y > -delta_plane(u, w, eps)


def in_layer(points, axis: str, eps):
    """`True` where a point is in the flowing layer of rotation `axis` (`-delta < y <= 0`),
    `False` in the bulk (`y <= -delta`; points exactly on the boundary belong to the bulk)."""
    u, y, w = to_plane(points, axis)
    return in_layer_plane(u, y, w, eps)


# --------------------------------------------------------------------------------------
# The velocity field
# --------------------------------------------------------------------------------------


def velocity_plane(u, y, w, eps, layer=None, continued=False):
    """Piecewise velocity field of one rotation in plane coordinates.

    Bulk (solid-body rotation, clockwise): `u' = y`, `y' = -u`.
    Flowing layer: `u' = (delta + y)/eps^2`, `y' = u*y/delta`. Always `w' = 0`.

    **Arguments:**

    - `u, y, w`: plane coordinates (arrays of one shape).
    - `eps`: layer depth parameter in `(0, 1)`.
    - `layer`: optional boolean array forcing the region (`True`: layer formula, `False`:
      bulk formula) whatever the position. The event-located integrator uses it to
      integrate one region at a time; `None` applies the region test.
    - `continued`: if `True`, the layer formula past the wall (`|u| > L`) uses
      `|delta_signed_plane|` in place of `delta` (inside the wall nothing changes). With
      it the boundary function falls at the same rate on both sides of the wall,
      `d/dt (y + delta_signed) = -u`, so an integrator step that overshoots the wall
      corner keeps `g` falling and leaves the layer; with the clamped `delta = 0` the
      layer field there is `(y/eps^2, 0)`, which stands still on the free surface.

    **Returns:** the tuple `(du, dy, dw)`.
    """
    xp, _ = array_namespace(u, y, w, eps)
    if continued:
        d = xp.abs(delta_signed_plane(u, w, eps))
        if layer is None:
            layer = y > -delta_plane(u, w, eps)
    else:
        d = delta_plane(u, w, eps)
        if layer is None:
            layer = y > -d
    d_safe = xp.where(d > 0, d, 1.0)
    du_layer = (d + y) / (eps * eps)
    dy_layer = xp.where(d > 0, u * y / d_safe, 0.0)
    du = xp.where(layer, du_layer, y)
    dy = xp.where(layer, dy_layer, -u)
    return du, dy, xp.zeros_like(w)


def velocity(points, axis: str, eps, layer=None):
    """Velocity of the rotation about `axis` at `points` (shape `(..., 3)` in and out).

    **Arguments:**

    - `points`: array of shape `(..., 3)`.
    - `axis`: `"z"` or `"x"`.
    - `eps`: layer depth parameter in `(0, 1)`.
    - `layer`: optional boolean array of shape `(...)` forcing the region (see
      `velocity_plane`).

    **Returns:** array of shape `(..., 3)`: `(xdot, ydot, zdot)`.
    """
    u, y, w = to_plane(points, axis)
    du, dy, dw = velocity_plane(u, y, w, eps, layer)
    return from_plane(du, dy, dw, axis)


# --------------------------------------------------------------------------------------
# Domain and input checks (host side, for concrete inputs)
# --------------------------------------------------------------------------------------


def random_points(n: int, seed: int = 0) -> np.ndarray:
    """`n` points uniform in volume in the half ball `|p| <= 1, y <= 0` (float64 NumPy)."""
    if int(n) != n or n < 1:
        raise ValueError(f"number of points must be a whole number >= 1, got {n!r}")
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(int(n), 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    p *= rng.uniform(0.0, 1.0, (int(n), 1)) ** (1.0 / 3.0)
    p[:, 1] = -np.abs(p[:, 1])
    return p


def in_domain(points, tol: float = DOMAIN_TOL):
    """`True` where a point lies in the half ball `|p| <= 1, y <= 0` up to `tol`."""
    p = np.asarray(points, dtype=np.float64)
    return (np.linalg.norm(p, axis=-1) <= 1.0 + tol) & (p[..., 1] <= tol)


def is_concrete(a) -> bool:
    """`False` for an abstract value (inside a caller's `jit`/`vmap`): the checks skip it."""
    return not isinstance(a, jax.core.Tracer)


def check_points(points, tol: float = DOMAIN_TOL, name: str = "points"):
    """Validate points of the half-full tumbler; return them as a float64 array.

    Raises `ValueError` naming the problem and the first offending index and value:
    a wrong shape, NaN or inf, a point outside the ball `|p| <= 1` or above the free surface
    `y <= 0` (beyond `tol`). Abstract values (inside a caller's `jit`/`vmap`) are returned
    unchecked.
    """
    if not is_concrete(points):
        return points
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 0 or p.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., 3), got shape {p.shape}")
    lead = p.shape[:-1]
    flat = p.reshape(-1, 3)

    def where(mask):
        k = int(np.argmax(mask))
        if not lead:
            return "(single point)", flat[k]
        idx = np.unravel_index(k, lead)
        i = int(idx[0]) if len(idx) == 1 else tuple(int(j) for j in idx)
        return f"index {i}", flat[k]

    bad = ~np.isfinite(flat).all(axis=-1)
    if bad.any():
        i, v = where(bad)
        raise ValueError(f"{name} contain NaN or inf: {i} is {v.tolist()}")
    r = np.linalg.norm(flat, axis=-1)
    bad = r > 1.0 + tol
    if bad.any():
        i, v = where(bad)
        raise ValueError(
            f"{name} outside the tumbler (|p| > 1): {i} is {v.tolist()} "
            f"with |p| = {np.linalg.norm(v):.17g}"
        )
    bad = flat[:, 1] > tol
    if bad.any():
        i, v = where(bad)
        raise ValueError(f"{name} above the free surface (y > 0): {i} is {v.tolist()}")
    return points


def check_point(q, name: str = "q0") -> np.ndarray:
    """Validate one point of the tumbler, shape `(3,)` and finite (then `check_points`);
    returns it as a float64 array."""
    a = np.asarray(q, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be one finite point (x, y, z) of shape (3,), got shape "
                         f"{a.shape}")
    check_points(a, name=name)
    return a


def check_eps(eps, name: str = "eps"):
    """Validate a layer depth parameter: finite and strictly inside `(0, 1)`."""
    if not is_concrete(eps):
        return eps
    e = np.asarray(eps, dtype=np.float64)
    bad = ~(np.isfinite(e) & (e > 0.0) & (e < 1.0))
    if bad.any():
        v = e[bad].ravel()[0] if e.ndim else e
        raise ValueError(f"{name} must lie in the open interval (0, 1), got {float(v)!r}")
    return eps


def check_periods(periods, minimum: int = 0, name: str = "periods") -> int:
    """Validate a period count: a whole number `>= minimum` (not a bool); returns `int`."""
    return check_int(periods, name, minimum)


def check_protocol(points, eps_z, eps_x, theta_z, theta_x, periods=None, min_periods: int = 0):
    """Validate the inputs of a blinking protocol: points (skipped if `None`), both layer
    depths and both angles (scalars), and the period count (skipped if `None`)."""
    if points is not None:
        check_points(points)
    for name, v in (("eps_z", eps_z), ("eps_x", eps_x), ("theta_z", theta_z),
                    ("theta_x", theta_x)):
        check_scalar(v, name)
    check_eps(eps_z, "eps_z")
    check_eps(eps_x, "eps_x")
    check_theta(theta_z, "theta_z")
    check_theta(theta_x, "theta_x")
    if periods is not None:
        check_periods(periods, min_periods)


def check_theta(theta, name: str = "theta", unit: str = "rad"):
    """Validate a rotation angle: finite, `>= 0` and at most `THETA_MAX` radians.

    `unit`: `"rad"` (the API) or `"deg"` (`theta` given in degrees, as the CLI and scene
    files take it): the bound is converted and the message speaks the user's unit.
    """
    if not is_concrete(theta):
        return theta
    if unit not in ("rad", "deg"):
        raise ValueError(f"unit must be 'rad' or 'deg', got {unit!r}")
    if isinstance(theta, bool | np.bool_):
        raise ValueError(f"{name} must be a number, got {theta!r}")
    try:
        t = np.asarray(theta, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {theta!r}") from None
    hi = THETA_MAX if unit == "rad" else float(np.rad2deg(THETA_MAX))
    words = "radians" if unit == "rad" else "degrees"
    bad = ~(np.isfinite(t) & (t >= 0.0) & (t <= hi))
    if bad.any():
        v = float(t[bad].ravel()[0] if t.ndim else t)
        raise ValueError(f"{name} must be finite and >= 0 ({words}), at most {hi:.6g}, got "
                         f"{v!r} ({words})")
    return theta


#: Largest rotation angle accepted (radians, about 1.6e5 turns): beyond it a float64 angle
#: no longer resolves the phase of an orbit to better than ~1e-10.
THETA_MAX = 1e6


def check_scalar(value, name: str = "value") -> float:
    """Validate a real scalar (a number, not a bool, not an array); returns it as `float`.

    Abstract values (inside a caller's `jit`/`vmap`) are returned unchecked.
    """
    if not is_concrete(value):
        return value
    if isinstance(value, bool | np.bool_) or isinstance(value, str | bytes):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if np.ndim(value) != 0:
        raise ValueError(f"{name} must be a scalar, got an array of shape {np.shape(value)}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None


def check_int(value, name: str = "value", minimum: int | None = 0,
              maximum: int | None = None) -> int:
    """Validate a count: a whole number (an `int`, or a float with an integral value; never a
    bool) in `[minimum, maximum]` (`None`: `guard.COUNT_MAX`, the bound on any amount of
    work); returns it as `int`."""
    ok = not isinstance(value, bool | np.bool_ | str | bytes) and np.ndim(value) == 0
    if ok:
        try:
            f = float(value)
            ok = bool(np.isfinite(f)) and f == int(value)
        except (TypeError, ValueError, OverflowError):
            ok = False
    rng = (f">= {minimum}" if maximum is None else f"in {minimum}..{maximum}") \
        if minimum is not None else ("" if maximum is None else f"<= {maximum}")
    if not ok:
        raise ValueError(f"{name} must be a whole number{' ' + rng if rng else ''}, "
                         f"got {value!r}")
    v = int(value)
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        raise ValueError(f"{name} must be a whole number {rng}, got {value!r}")
    if maximum is None and v > COUNT_MAX:
        raise ValueError(f"{name} = {value!r} is too large: at most {COUNT_MAX:.3g}")
    return v


def check_optional_int(value, name: str = "value", minimum: int | None = 0) -> int | None:
    """`None` (an option not given) as it is, otherwise `check_int(value, name, minimum)`."""
    return None if value is None else check_int(value, name, minimum)


def check_positive(value, name: str = "value", allow_zero: bool = False) -> float:
    """Validate a tolerance or step: a finite real scalar `> 0` (`>= 0` with `allow_zero`)."""
    v = check_scalar(value, name)
    if not is_concrete(v):
        return v
    if not (np.isfinite(v) and (v >= 0 if allow_zero else v > 0)):
        raise ValueError(f"{name} must be a finite number {'>=' if allow_zero else '>'} 0, "
                         f"got {value!r}")
    return v


__all__ += ["THETA_MAX", "COUNT_MAX", "check_scalar", "check_int", "check_positive",
            "check_optional_int", "check_point", "is_concrete", "array_namespace"]
