"""Counter-based Gaussian numbers for the diffusion steps: cheap, reproducible, batch-free.

A diffusion step needs three standard normal numbers per tracer. `jax.random` (threefry)
costs several exact maps per step on CPU (one `fold_in` and two blocks of 20 rounds per
step), more than the step's advection; here the per-tracer stream is keyed once by
`jax.random` and each step's numbers come from a counter hash:

- `stream_keys(key, n)`: `fold_in(key, i)` for tracer `i` (threefry), its key data as one
  64-bit seed per tracer;
- `normals3(seed, counter)`: three SplitMix64 outputs (the third gives the uniform of the
  Metropolis acceptance); of the first two (Steele, Lea & Flood, OOPSLA 2014: the
  finaliser of the Weyl sequence `seed + c * 0x9E3779B97F4A7C15`, which passes BigCrush on
  consecutive counters) at counters `3 c` and `3 c + 1`, cut into four 32-bit uniforms in
  `(0, 1)`, then Box–Muller (`sqrt(-2 log u1) (cos, sin)(2 pi u2)`, and the cosine of a
  second pair): three independent N(0, 1) numbers, tails to 6.6 sd.

The numbers depend only on the tracer's key and the counter, never on the batch: the same
seed gives bitwise the same numbers through every entry point.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from tumbler_ode.core import fastmath

__all__ = ["stream_keys", "splitmix64", "normals3", "second_uniform"]

_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def stream_keys(key, n: int, start: int = 0):
    """One 64-bit seed per tracer `i = start..start+n-1`: the key data of `fold_in(key, i)`."""
    ks = jax.vmap(lambda i: jax.random.fold_in(key, i))(start + jnp.arange(n))
    d = jax.random.key_data(ks).astype(jnp.uint64)
    return (d[..., 0] << np.uint64(32)) | d[..., 1]


def splitmix64(seed, counter):
    """SplitMix64 output number `counter` of the stream `seed` (uint64 arrays)."""
    z = seed + (counter.astype(jnp.uint64) + np.uint64(1)) * _GAMMA
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def _unit(bits32):
    # (k + 0.5) / 2^32: in (0, 1), never 0
    return (bits32.astype(jnp.float64) + 0.5) * (1.0 / 4294967296.0)


def normals3(seed, counter):
    """Three N(0, 1) numbers and one uniform in `(0, 1)` per seed: `(xi, u)` with `xi` of
    shape `seed.shape + (3,)` (float64) and `u` of shape `seed.shape` (the Metropolis
    acceptance of a reflected step). Three SplitMix64 words at `3 c, 3 c + 1, 3 c + 2`."""
    c = counter.astype(jnp.uint64) * np.uint64(3)
    a = splitmix64(seed, c)
    b = splitmix64(seed, c + np.uint64(1))
    e = splitmix64(seed, c + np.uint64(2))
    lo = np.uint64(0xFFFFFFFF)
    u1, u2 = _unit(a >> np.uint64(32)), _unit(a & lo)
    u3, u4 = _unit(b >> np.uint64(32)), _unit(b & lo)
    r1 = jnp.sqrt(-2.0 * jnp.log(u1))
    r2 = jnp.sqrt(-2.0 * jnp.log(u3))
    s1, c1 = fastmath.sincos(2.0 * jnp.pi * (u2 - 0.5))
    _, c2 = fastmath.sincos(2.0 * jnp.pi * (u4 - 0.5))
    return jnp.stack((r1 * c1, r1 * s1, r2 * c2), axis=-1), _unit(e >> np.uint64(32))


def second_uniform(seed, counter):
    """A second uniform in `(0, 1)` of step `counter`: the low 32 bits of the third word of
    `normals3` (whose high bits give its uniform), independent of the other four numbers
    (the switch of the two-region interface rule, `boundaries.skew_step`)."""
    e = splitmix64(seed, counter.astype(jnp.uint64) * np.uint64(3) + np.uint64(2))
    return _unit(e & np.uint64(0xFFFFFFFF))
