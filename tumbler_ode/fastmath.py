"""Vectorisable float64 `atan2` and `sincos` written in plain JAX arithmetic.

XLA's CPU backend evaluates float64 `atan2`, `sin` and `cos` one element at a time
(about 25 ns per `atan2` on this project's machines), which made them the cost of the
exact map. These versions are the Cephes (S. L. Moshier) rational and polynomial
approximations with Cody-Waite range reduction, written with `jnp` arithmetic and
`jnp.where` only, so XLA fuses them into the surrounding loop and vectorises them
(AVX2/AVX-512). Accuracy: within 2 ulp of the correctly rounded result on the ranges
the exact map uses (`tests/test_fastmath.py` checks this against NumPy/mpmath).

Derivatives are defined analytically (`jax.custom_jvp`), so `jax.jvp`/`jax.jacfwd` of the
exact map see `d atan2 = (x dy - y dx) / (x^2 + y^2)` and `d sin = cos`.

`sincos` is accurate for `|a| <= 1e5` (three-term Cody-Waite reduction); the exact map
only calls it with `|a| < 2*pi`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["atan2", "sincos", "sin", "cos"]

# Cephes atan.c: atan(x) = x + x^3 P(x^2)/Q(x^2) on [0, 0.66].
_ATAN_P = (
    -8.750608600031904122785e-1,
    -1.615753718733365076637e1,
    -7.500855792314704667340e1,
    -1.228866684490136173410e2,
    -6.485021904942025371773e1,
)
_ATAN_Q = (  # leading coefficient 1
    2.485846490142306297962e1,
    1.650270098316988542046e2,
    4.328810604912902668951e2,
    4.853903996359136964868e2,
    1.945506571482613964425e2,
)
_MOREBITS = 6.123233995736765886130e-17  # pi/2 - fl(pi/2)
_PIO2 = 1.5707963267948966
_PIO4 = 0.7853981633974483
_PI = 3.141592653589793
_T3P8 = 2.41421356237309504880  # tan(3 pi / 8)

# Cephes sin.c
_SIN_C = (
    1.58962301576546568060e-10,
    -2.50507477628578072866e-8,
    2.75573136213857245213e-6,
    -1.98412698295895385996e-4,
    8.33333333332211858878e-3,
    -1.66666666666666307295e-1,
)
_COS_C = (
    -1.13585365213876817300e-11,
    2.08757008419747316778e-9,
    -2.75573141792967388112e-7,
    2.48015872888517045348e-5,
    -1.38888888888730564116e-3,
    4.16666666666665929218e-2,
)
_DP1 = 7.85398125648498535156e-1
_DP2 = 3.77489470793079817668e-8
_DP3 = 2.69515142907905952645e-15
_FOPI = 1.27323954473516268615  # 4/pi


def _polevl(x, coeffs):
    acc = jnp.full_like(x, coeffs[0])
    for c in coeffs[1:]:
        acc = acc * x + c
    return acc


def _p1evl(x, coeffs):
    acc = x + coeffs[0]
    for c in coeffs[1:]:
        acc = acc * x + c
    return acc


def _atan_kernel(num, den):
    """atan(num/den) for 0 <= num <= den (den > 0), result in [0, pi/4]."""
    # Reduction (Cephes): for t = num/den > 0.66 use atan(t) = pi/4 + atan((t-1)/(t+1)).
    big = num > 0.66 * den
    t = jnp.where(big, (num - den) / (num + den), num / den)
    z = t * t
    p = t + t * (z * _polevl(z, _ATAN_P) / _p1evl(z, _ATAN_Q))
    return jnp.where(big, _PIO4 + (p + 0.5 * _MOREBITS), p)


@jax.custom_jvp
def atan2(y, x):
    """Four-quadrant arctangent of `y/x` (float64, vectorisable); `atan2(+-0, -x) = +-pi`.

    Same conventions as `jnp.arctan2` for finite inputs, including signed zeros of `y`;
    `atan2(0, 0) = 0`.
    """
    ay, ax = jnp.abs(y), jnp.abs(x)
    swap = ay > ax
    mx = jnp.where(swap, ay, ax)
    mn = jnp.where(swap, ax, ay)
    a = _atan_kernel(mn, jnp.where(mx > 0, mx, 1.0))
    a = jnp.where(swap, (_PIO2 - a) + _MOREBITS, a)
    a = jnp.where(jnp.signbit(x), (_PI - a) + 2.0 * _MOREBITS, a)
    return jnp.where(jnp.signbit(y), -a, a)


@atan2.defjvp
def _atan2_jvp(primals, tangents):
    y, x = primals
    dy, dx = tangents
    r2 = x * x + y * y
    r2 = jnp.where(r2 > 0, r2, 1.0)
    return atan2(y, x), (x * dy - y * dx) / r2


def _sincos_impl(a):
    sign_s = jnp.where(a < 0, -1.0, 1.0)
    x = jnp.abs(a)
    j = jnp.floor(x * _FOPI)
    odd = jnp.mod(j, 2.0) == 1.0
    j = jnp.where(odd, j + 1.0, j)
    z = ((x - j * _DP1) - j * _DP2) - j * _DP3
    octant = jnp.mod(j, 8.0)
    zz = z * z
    ps = z + z * zz * _polevl(zz, _SIN_C)
    pc = 1.0 - 0.5 * zz + zz * zz * _polevl(zz, _COS_C)
    # octant 0: (s, c) = (ps, pc); 2: (pc, -ps); 4: (-ps, -pc); 6: (-pc, ps)
    swap = (octant == 2.0) | (octant == 6.0)
    s = jnp.where(swap, pc, ps)
    c = jnp.where(swap, ps, pc)
    s = jnp.where(octant >= 4.0, -s, s) * sign_s
    c = jnp.where((octant == 2.0) | (octant == 4.0), -c, c)
    return s, c


@jax.custom_jvp
def sincos(a):
    """`(sin(a), cos(a))` from one range reduction (float64, vectorisable, `|a| <= 1e5`)."""
    return _sincos_impl(a)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (a,), (da,) = primals, tangents
    s, c = sincos(a)
    return (s, c), (c * da, -s * da)


def sin(a):
    """`sin(a)`, see `sincos`."""
    return sincos(a)[0]


def cos(a):
    """`cos(a)`, see `sincos`."""
    return sincos(a)[1]
