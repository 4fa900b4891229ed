"""Vectorisable float64 `atan2` and `sincos` written in plain JAX arithmetic.

XLA's CPU backend evaluates float64 `atan2`, `sin` and `cos` one element at a time
(about 25 ns per `atan2` on this project's machines), which made them the cost of the
exact map. These versions are polynomials written with `jnp` arithmetic and a few
`jnp.where`, so XLA fuses them into the surrounding loop and vectorises them
(AVX2/AVX-512). Accuracy: within 2 ulp of the correctly rounded result on the ranges
the exact map uses (`tests/test_fastmath.py` checks this against NumPy/mpmath).

The kernels (one each, shared by every entry point):

- `sin`/`cos` on `|a| <= pi/2 + 0.02`: `a + a^3 S(a^2)` and `1 - a^2/2 + a^4 C(a^2)`,
  `S` and `C` of degree 7, with no range reduction (`sincos_halfpi`). The exact map's phase
  angles already lie in `[-pi/2, pi/2]`, so it calls this kernel directly; `sincos` adds
  one reduction by a multiple of `pi` (three-term Cody-Waite, accurate for `|a| <= 1e5`).
- `atan(t)` on `|t| <= 1/2`: `t + t^3 P(t^2)`, `P` of degree 11; the ratio `q = min/max`
  of the two arguments is reduced with `atan(q) = pi/4 + atan((q - 1)/(q + 1))` above
  `1/2` (where `min - max` is exact), with ONE division (`atan2`, `atan2_halfplane`).

No division hides in a rational approximation and no `remainder` (a scalar `fmod` call on
XLA:CPU) in a range reduction. The coefficients are Chebyshev fits made at 60 digits by
`fit_coefficients` (mpmath); `tests/test_exact_cost.py` refits them and compares.

Derivatives are defined analytically (`jax.custom_jvp`), so `jax.jvp`/`jax.jacfwd` of the
exact map see `d atan2 = (x dy - y dx) / (x^2 + y^2)` and `d sin = cos`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["atan2", "atan2_halfplane", "sincos", "sincos_halfpi", "sin", "cos",
           "fit_coefficients"]

#: `(sin(a) - a) / a^3 = S(a^2)` on `a^2 <= (pi/2 + 0.02)^2`, highest degree first.
_SIN_S = (
    2.714559712854687e-15,
    -7.642310069491192e-13,
    1.6058910901968357e-10,
    -2.5052106230451426e-08,
    2.755731920306439e-06,
    -0.000198412698411529,
    0.008333333333332997,
    -0.16666666666666663,
)
#: `(cos(a) - 1 + a^2/2) / a^4 = C(a^2)` on the same range.
_COS_C = (
    -1.5126272956080674e-16,
    4.7769620404404665e-14,
    -1.1470675258116685e-11,
    2.0876755820140385e-09,
    -2.755731921233281e-07,
    2.4801587301520037e-05,
    -0.0013888888888888688,
    0.041666666666666664,
)
#: `(atan(t) - t) / t^3 = P(t^2)` on `t^2 <= 1.0001 / 4`.
_ATAN_P = (
    0.009657528847299063,
    -0.026724891936728397,
    0.04138299693434285,
    -0.051031213737000695,
    0.05853581609983369,
    -0.06663027054366831,
    0.07691986361936261,
    -0.09090889737511719,
    0.11111110348998796,
    -0.14285714267499244,
    0.1999999999977001,
    -0.33333333333332227,
)
#: Fit ranges of the kernels (in the squared variable) and numbers of coefficients.
_FITS = {"S": (2.5306329533441355, 8), "C": (2.5306329533441355, 8),
         "P": (0.250025, 12)}

_MOREBITS = 6.123233995736765886130e-17  # pi/2 - fl(pi/2)
_PIO2 = 1.5707963267948966
_PIO4 = 0.7853981633974483
_PI = 3.141592653589793
_INV_PI = 0.3183098861837907
# pi in three parts (Cephes sin.c's DP1..DP3 times 4): k * _PI_A is exact for |k| < 2^23
_PI_A = 4 * 7.85398125648498535156e-1
_PI_B = 4 * 3.77489470793079817668e-8
_PI_C = 4 * 2.69515142907905952645e-15
_TINY = 1e-300


def _horner(x, coeffs):
    acc = coeffs[0] * x + coeffs[1]
    for c in coeffs[2:]:
        acc = acc * x + c
    return acc


# --------------------------------------------------------------------------------------
# sin and cos
# --------------------------------------------------------------------------------------


def _sincos_halfpi_impl(a):
    z = a * a
    s = a + (a * z) * _horner(z, _SIN_S)
    c = (1.0 - 0.5 * z) + (z * z) * _horner(z, _COS_C)
    return s, c


def _sincos_derivative(f):
    """`f` (returning `(sin a, cos a)`) as a `jax.custom_jvp` with the exact derivative
    `(cos a, -sin a) da`, so autodiff never differentiates the polynomial."""
    f = jax.custom_jvp(f)

    @f.defjvp
    def _jvp(primals, tangents):
        (a,), (da,) = primals, tangents
        s, c = f(a)
        return (s, c), (c * da, -s * da)

    return f


@_sincos_derivative
def sincos_halfpi(a):
    """`(sin(a), cos(a))` for `|a| <= pi/2 + 0.02` (no range reduction; outside that range
    the result is wrong). Within 1 ulp of 1 in absolute terms, and relatively accurate for
    small `|a|` (`sin(a) = a (1 + O(a^2))`)."""
    return _sincos_halfpi_impl(a)


def _sincos_impl(a):
    # one reduction: a = k pi + z, |z| <= pi/2; sin and cos change sign with k odd
    k = jnp.round(a * _INV_PI)
    z = ((a - k * _PI_A) - k * _PI_B) - k * _PI_C
    half = 0.5 * k
    sign = jnp.where(half == jnp.floor(half), 1.0, -1.0)
    s, c = _sincos_halfpi_impl(z)
    return s * sign, c * sign


@_sincos_derivative
def sincos(a):
    """`(sin(a), cos(a))` from one range reduction (float64, vectorisable, `|a| <= 1e5`)."""
    return _sincos_impl(a)


def sin(a):
    """`sin(a)`, see `sincos`."""
    return sincos(a)[0]


def cos(a):
    """`cos(a)`, see `sincos`."""
    return sincos(a)[1]


# --------------------------------------------------------------------------------------
# atan2
# --------------------------------------------------------------------------------------


def _atan_unit(mn, mx):
    """`atan(mn / mx)` for `0 <= mn <= mx` (`atan(0/0) = 0`), in `[0, pi/4]`, with one
    division."""
    big = mn > 0.5 * mx  # then mn - mx is exact (Sterbenz)
    num = jnp.where(big, mn - mx, mn)
    den = jnp.maximum(jnp.where(big, mn + mx, mx), _TINY)
    t = num / den
    z = t * t
    p = t + (t * z) * _horner(z, _ATAN_P)
    return jnp.where(big, _PIO4 + (p + 0.5 * _MOREBITS), p)


def _atan2_halfplane_impl(y, x):
    ay = jnp.abs(y)
    a = _atan_unit(jnp.minimum(ay, x), jnp.maximum(ay, x))
    a = jnp.where(ay > x, (_PIO2 - a) + _MOREBITS, a)
    return jnp.where(y < 0, -a, a)


@jax.custom_jvp
def atan2_halfplane(y, x):
    """`atan2(y, x)` for `x >= 0` only (the right half-plane), in `[-pi/2, pi/2]`.

    Cheaper than `atan2` (no quadrant logic); `atan2_halfplane(0, 0) = 0` and the sign of a
    zero `y` is not kept. For `x < 0` the result is wrong.
    """
    return _atan2_halfplane_impl(y, x)


def _atan2_tangent(y, x, dy, dx):
    r2 = x * x + y * y
    r2 = jnp.where(r2 > 0, r2, 1.0)
    return (x * dy - y * dx) / r2


@atan2_halfplane.defjvp
def _atan2_halfplane_jvp(primals, tangents):
    y, x = primals
    dy, dx = tangents
    return atan2_halfplane(y, x), _atan2_tangent(y, x, dy, dx)


@jax.custom_jvp
def atan2(y, x):
    """Four-quadrant arctangent of `y/x` (float64, vectorisable); `atan2(+-0, -x) = +-pi`.

    Same conventions as `jnp.arctan2` for finite inputs, including signed zeros of `y`;
    `atan2(0, 0) = 0`.
    """
    ay, ax = jnp.abs(y), jnp.abs(x)
    a = _atan_unit(jnp.minimum(ay, ax), jnp.maximum(ay, ax))
    a = jnp.where(ay > ax, (_PIO2 - a) + _MOREBITS, a)
    a = jnp.where(jnp.signbit(x), (_PI - a) + 2.0 * _MOREBITS, a)
    return jnp.where(jnp.signbit(y), -a, a)


@atan2.defjvp
def _atan2_jvp(primals, tangents):
    y, x = primals
    dy, dx = tangents
    return atan2(y, x), _atan2_tangent(y, x, dy, dx)


# --------------------------------------------------------------------------------------
# where the coefficients come from
# --------------------------------------------------------------------------------------


def fit_coefficients(dps: int = 50, nodes: int = 80) -> dict:
    """Refit the kernels' coefficients (needs `mpmath`, the `test` extra).

    Each reduced function (`S`, `C`, `P` above) is fitted by weighted least squares at
    `nodes` Chebyshev points of its range, at `dps` digits, weighted by how its error
    reaches the result (`a^3` for `sin`, `a^4` for `cos`, `t^3` for `atan`). The
    coefficients are rounded to float64 one at a time, lowest order first, refitting the
    higher ones after each rounding: rounding a fitted constant term alone (`-1/6`) would
    bias `sin` by up to 3e-17 at `pi/2`, a systematic error that an invariant accumulates
    over 10^4 periods.

    **Returns:** `{"S": (...), "C": (...), "P": (...)}`, highest degree first, and
    `"error"`: the largest weighted error of each rounded fit (the absolute error it adds
    to `sin`, `cos` or `atan`), as floats.
    """
    import mpmath as mp  # optional: a dev dependency, used only to refit the polynomials

    def base(kind, z):
        r = mp.sqrt(z)
        if kind == "S":
            return (mp.sin(r) - r) / (z * r)
        if kind == "C":
            return (mp.cos(r) - 1 + z / 2) / (z * z)
        return (mp.atan(r) - r) / (z * r)

    weight_power = {"S": mp.mpf(3) / 2, "C": mp.mpf(2), "P": mp.mpf(3) / 2}
    out: dict[str, tuple | dict[str, float]] = {}
    err: dict[str, float] = {}
    with mp.workdps(dps):
        bounds = {"S": (mp.pi / 2 + mp.mpf("0.02")) ** 2, "C": (mp.pi / 2 + mp.mpf("0.02")) ** 2,
                  "P": mp.mpf("0.25") * mp.mpf("1.0001")}
        for kind, (_, n) in _FITS.items():
            b = bounds[kind]
            zs = [b * (1 - mp.cos(mp.pi * (i + mp.mpf(1) / 2) / nodes)) / 2 for i in range(nodes)]
            ws = [z ** weight_power[kind] for z in zs]
            fs = [base(kind, z) for z in zs]
            fixed: list = []  # rounded coefficients, lowest order first
            for k in range(n):
                # residual after the fixed low-order terms; fit the orders k..n-1
                rhs = [w * (f - sum(mp.mpf(c) * z**j for j, c in enumerate(fixed)))
                       for z, w, f in zip(zs, ws, fs, strict=True)]
                A = mp.matrix([[w * z**j for j in range(k, n)]
                               for z, w in zip(zs, ws, strict=True)])
                sol, _ = mp.qr_solve(A, mp.matrix(rhs))
                fixed.append(float(sol[0]))
            out[kind] = tuple(reversed(fixed))
            fine = [b * i / 2000 for i in range(1, 2001)]
            err[kind] = float(max(abs(z ** weight_power[kind] * (base(kind, z) - sum(
                mp.mpf(c) * z**j for j, c in enumerate(fixed)))) for z in fine))
    out["error"] = err
    return out
