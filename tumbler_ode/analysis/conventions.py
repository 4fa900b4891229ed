"""Intensity curves under conventions the paper does not state: other bins, colours, sampling.

The project's convention (`docs/MODEL.md`, `tumbler_ode.core.shells`, `mixing`) is one
reading of the paper's Sec. 2. This module computes `I(n)` under the other readings that
issue 15 lists, so that `validation/val_paper.py` can say which of the paper's verdicts
hang on them:

- **the bin layout**: `N` bins per direction; the **pole axis** of the longitude/latitude
  bins (`"y"`, the vertical: the project's; `"z"` or `"x"`, a rotation axis); the
  **definition of latitude** (`"height"`: equal steps in the coordinate along the pole,
  equal-area bins, the project's; `"angle"`: equal steps in the latitude angle
  `asin(y / Rbar)`, bins that shrink towards the pole);
- **the layer tracers**: `"out"` (in no bin, the project's) or `"top"` (counted in the top
  latitude row at their longitude, as if the cap were folded onto the bulk zone's edge);
- **the empty cap**: `"bulk"` (latitude bins span the bulk zone `[-Rbar, y_c]`, the
  project's) or `"sphere"` (they span the whole sphere `[-Rbar, Rbar]`; the bins of the
  empty upper cap hold no tracer and are skipped, like every empty bin);
- **the plane of the initial segregation**: gray where `x >= 0` (the project's) or `z >= 0`;
- **the sampling**: after every period (the project's) or also after the first rotation of
  each period (`per_rotation=True`).

The tracers are always the paper's (`shells.seed_tracers(rbar, eps, 14, 10)`: an even
140 x 140 grid in `(phi, y)` over the bulk zone). Since that grid depends only on
`N * M = 140`, they are also the tracers of `N = 10, M = 14` and of `N = 20, M = 7`: a
different `N` here is the paper's run binned differently. The pole and latitude variants
bin the same tracers into bins that are not all the same size and that the edge `y = y_c`
of the bulk zone may cut; empty bins are skipped (`mixing.intensity_from_counts`).

One compiled `fori_loop` kernel (`curves`) advances the tracers with
`exact.period_map_components`' rotations and evaluates every requested binning on the
same positions each period: the map (the expensive part) is shared by all the variants of
a run. With the project's binning alone it gives `mixing.intensity_curve`'s numbers bit
for bit (`tests/test_conventions.py`).

`fit_free_amplitude` is the other fit form of issue 15: `I(n) ~ A exp(-n/tau) + bias`
with `A` free (the project's fit ties `A = I(0) - bias`).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from scipy.optimize import least_squares

from tumbler_ode.analysis import mixing
from tumbler_ode.core import exact, fastmath, shells
from tumbler_ode.core.protocol import Protocol

__all__ = [
    "Binning",
    "PAPER",
    "STUDY_VARIANTS",
    "SEED_N",
    "SEED_M",
    "bin_index",
    "gray_of",
    "intensity",
    "rotations",
    "curves",
    "fit_free_amplitude",
]

#: The paper's tracer grid: `N = 14` bins of `M = 10` tracers per direction (140 x 140).
SEED_N, SEED_M = 14, 10

POLES = ("y", "z", "x")
LATITUDES = ("height", "angle")
LAYERS = ("out", "top")
CAPS = ("bulk", "sphere")
GRAYS = ("x", "z")


@dataclasses.dataclass(frozen=True)
class Binning:
    """One reading of the paper's bins and colours (hashable: a static kernel argument).

    - `N`: bins per direction (`N x N` bins);
    - `pole`: the axis of the longitude/latitude bins, `"y"` (the project's), `"z"`, `"x"`;
    - `latitude`: `"height"` (equal steps along the pole: equal area) or `"angle"`
      (equal steps of the latitude angle; pole `"y"` only);
    - `layer`: layer tracers `"out"` of every bin or in the `"top"` row (pole `"y"` only);
    - `cap`: latitude bins over the `"bulk"` zone or the whole `"sphere"` (pole `"y"`; the
      pole `"z"`/`"x"` bins always span the sphere's `[-Rbar, Rbar]` along the pole);
    - `gray`: the initial segregation, gray where `x >= 0` (`"x"`) or `z >= 0` (`"z"`).
    """

    N: int = SEED_N
    pole: str = "y"
    latitude: str = "height"
    layer: str = "out"
    cap: str = "bulk"
    gray: str = "x"

    def __post_init__(self):
        for name, allowed in (("pole", POLES), ("latitude", LATITUDES), ("layer", LAYERS),
                              ("cap", CAPS), ("gray", GRAYS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got "
                                 f"{getattr(self, name)!r}")
        if not isinstance(self.N, int) or isinstance(self.N, bool) or self.N < 1:
            raise ValueError(f"N must be an int >= 1, got {self.N!r}")
        if self.pole != "y" and (self.latitude, self.layer, self.cap) != ("height", "out",
                                                                           "bulk"):
            raise ValueError("pole 'z'/'x' bins take latitude 'height', layer 'out' and span "
                             "the sphere along the pole (cap 'bulk' is the default spelling)")
        if self.latitude == "angle" and self.cap == "sphere":
            raise ValueError("latitude 'angle' is defined over the bulk zone (cap 'bulk')")

    @property
    def is_paper(self) -> bool:
        """The project's convention (MODEL.md) with `N` bins."""
        return (self.pole, self.latitude, self.layer, self.cap, self.gray) == (
            "y", "height", "out", "bulk", "x")


#: The project's (the paper's reading in MODEL.md).
PAPER = Binning()

#: The variants of the study statistics (issue 15): name -> `Binning`.
STUDY_VARIANTS = {
    "paper (MODEL.md: pole y, equal-area height bins over the bulk zone, N = 14, layer "
    "out, gray x >= 0)": PAPER,
    "bins N = 10 (M = 14)": Binning(N=10),
    "bins N = 20 (M = 7)": Binning(N=20),
    "pole axis z (bins in longitude about z and height z over the sphere)": Binning(pole="z"),
    "pole axis x (bins in longitude about x and height x over the sphere)": Binning(pole="x"),
    "latitude = angle asin(y/Rbar) in equal steps (not equal area)": Binning(latitude="angle"),
    "layer tracers counted in the top row of bins": Binning(layer="top"),
    "bins over the whole sphere, the empty cap's bins skipped": Binning(cap="sphere"),
    "bins over the whole sphere, layer tracers binned where they are": Binning(cap="sphere",
                                                                               layer="top"),
    "initial segregation in the plane z = 0 (gray z >= 0)": Binning(gray="z"),
}


def gray_of(x, y, z, b: Binning):
    """The initial colour of tracers at `(x, y, z)` under `b` (gray where True)."""
    del y
    return (x if b.gray == "x" else z) >= 0.0


def bin_index(x, y, z, rbar, eps, b: Binning):
    """Bin `k*N + j` of points of shell `rbar` under `b` (latitude row `k`, longitude `j`),
    or `-1` for points in no bin. The project's binning is `shells.bin_index_components`
    itself, so it is bit for bit the paper's kernel."""
    N = b.N
    if b.is_paper:
        return shells.bin_index_components(x, y, z, rbar, eps, N)
    yc = shells.y_c(rbar, eps)
    layer = y > yc
    if b.pole == "y":
        lon = fastmath.atan2(x, z)
        if b.latitude == "angle":
            s = jnp.arcsin(jnp.clip(y / rbar, -1.0, 1.0))
            lo, hi = -0.5 * jnp.pi, jnp.arcsin(yc / rbar)
        else:
            s, lo = y, -rbar
            hi = yc if b.cap == "bulk" else rbar
    elif b.pole == "z":
        lon, s, lo, hi = fastmath.atan2(x, y), z, -rbar, rbar
    else:
        lon, s, lo, hi = fastmath.atan2(y, z), x, -rbar, rbar
    j = jnp.floor((lon + jnp.pi) * (N / (2.0 * jnp.pi))).astype(jnp.int32)
    j = jnp.where(j >= N, j - N, jnp.maximum(j, 0))
    k = jnp.clip(jnp.floor((s - lo) / (hi - lo) * N).astype(jnp.int32), 0, N - 1)
    idx = k * N + j
    if b.layer == "out":
        return jnp.where(layer, -1, idx)
    return idx  # "top": a layer tracer's height clips to the top row (cap "bulk") or is its own


def _counts(idx, gray, N):
    seg = jnp.where(idx < 0, N * N, idx) * 2 + jnp.asarray(gray, jnp.int32)
    c = jax.ops.segment_sum(jnp.ones(seg.shape, jnp.float64), seg,
                            num_segments=2 * N * N + 2).reshape(N * N + 1, 2)
    n = c[:, 0] + c[:, 1]
    return n[:-1], c[:-1, 1], n[-1]


def intensity(x, y, z, gray, rbar, eps, b: Binning):
    """`(I, left_out)` of tracers at `(x, y, z)` with colours `gray` under binning `b`
    (traceable). The project's binning goes through `mixing.intensity_left_xyz`."""
    if b.is_paper:
        return mixing.intensity_left_xyz(x, y, z, gray, rbar, eps, b.N)
    n, g, left = _counts(bin_index(x, y, z, rbar, eps, b), gray, b.N)
    return mixing.intensity_from_counts(n, g), left


def rotations(protocol: Protocol, *, reverse_z: bool = False, reverse_x: bool = False):
    """The two rotations of one period in the protocol's order, as functions of the
    coordinate tuple `(x, y, z)` (those of `exact.period_map_components`; traceable, so
    the protocol's fields may be traced). `reverse_z`, `reverse_x`: that rotation in the
    opposite sense, a convention variant: the mirror image `x -> -x` (about z) or
    `z -> -z` (about x) of the forward rotation.

    **Returns:** `(first, second)`."""

    def rz(c):
        x, y, z = c
        x = -x if reverse_z else x
        x, y = exact.rotate_plane(x, y, z, protocol.eps_z, protocol.theta_z)
        return (-x if reverse_z else x), y, z

    def rx(c):
        x, y, z = c
        z = -z if reverse_x else z
        z, y = exact.rotate_plane(z, y, x, protocol.eps_x, protocol.theta_x)
        return x, y, (-z if reverse_x else z)

    return (rz, rx) if protocol.order == "zx" else (rx, rz)


@functools.partial(jax.jit, static_argnames=("binnings", "mid", "size"))
def _kernel(c0, rbar, protocol, periods, binnings, mid, size):
    eps = protocol.eps_z
    grays = [gray_of(*c0, b) for b in binnings]

    def sample(c, which):
        out = [intensity(*c, grays[i], rbar, eps, binnings[i]) for i in which]
        return jnp.stack([o[0] for o in out]), jnp.stack([o[1] for o in out])

    everyone = tuple(range(len(binnings)))
    i0, l0 = sample(c0, everyone)
    first, second = rotations(protocol)
    nb, nm = len(binnings), len(mid)

    def body(i, carry):
        c, ib, lb, mb = carry
        if nm:
            c = first(c)
            mb = mb.at[i].set(sample(c, mid)[0])
            c = second(c)
        else:  # exactly the project's kernel step
            c = exact.period_map_components(*c, protocol, 1)
        i_n, l_n = sample(c, everyone)
        return c, ib.at[i].set(i_n), lb.at[i].set(l_n), mb

    init = (c0, jnp.full((size, nb), jnp.nan), jnp.zeros((size, nb)),
            jnp.full((size, max(nm, 1)), jnp.nan))
    _, ib, lb, mb = lax.fori_loop(0, periods, body, init)
    return i0, l0, ib, lb, mb


def curves(rbar, protocol: Protocol, periods: int, binnings=(PAPER,), *,
           per_rotation: tuple[int, ...] = ()):
    """`I(0..periods)` of one run (the paper's tracers, exact map) under several binnings.

    **Arguments:**

    - `rbar`: the shell; `protocol`: a symmetric `Protocol` of scalars; `periods`: an int.
    - `binnings`: a tuple of `Binning`s, all evaluated on the same tracer positions.
    - `per_rotation`: indices into `binnings` whose `I` is also taken after the first
      rotation of every period.

    **Returns:** `(I, left_out, I_mid)`: NumPy arrays of shape `(len(binnings), periods + 1)`
    (float64, int64) and `(len(per_rotation), periods)` (`I` after the first rotation of
    periods 1..p). With `binnings=(PAPER,)` and no `per_rotation`, `I` and `left_out` are
    bitwise those of `mixing.intensity_curve(rbar, protocol, periods)`.
    """
    binnings = tuple(binnings)
    if not binnings or not all(isinstance(b, Binning) for b in binnings):
        raise ValueError("binnings must be a non-empty tuple of Binning")
    mid = tuple(int(i) for i in per_rotation)
    if any(not 0 <= i < len(binnings) for i in mid):
        raise ValueError(f"per_rotation indices must lie in 0..{len(binnings) - 1}, got {mid}")
    shells.check_shell_protocol(rbar, protocol, periods)
    p = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), protocol)
    periods = int(periods)
    rb = jnp.asarray(rbar, jnp.float64)
    # the tracers seeded by the project's own compiled seeding (`mixing.seed_unchecked`): seeded
    # inside another program, XLA may round a few initial positions differently
    c0, _, _, _ = mixing.seed_unchecked(rb, p.eps_z, SEED_N, SEED_M)
    i0, l0, ib, lb, mb = _kernel(tuple(c0), rb, p, jnp.asarray(periods, jnp.int32), binnings,
                                 mid, periods)
    I = np.concatenate([np.asarray(i0)[:, None], np.asarray(ib).T], axis=1)
    L = np.concatenate([np.asarray(l0)[:, None], np.asarray(lb).T], axis=1).astype(np.int64)
    return I, L, (np.asarray(mb).T[: len(mid)] if mid else np.empty((0, periods)))


def fit_free_amplitude(I):
    """The fit form with a free amplitude, `I(n) ~ A exp(-n/tau) + bias` (`A`, `tau`,
    `bias` free; `0 <= A <= 2`, `0.05 <= tau <= 2e4`, `0 <= bias <= 1`), least squares
    (scipy) started from `mixing.fit_tau_bias`. **Returns:** `(B, 3)`: tau, bias, A."""
    I = np.atleast_2d(np.asarray(I, np.float64))
    n = np.arange(I.shape[1], dtype=float)
    start = mixing.fit_tau_bias(I)
    out = np.full((len(I), 3), np.nan)
    for k, c in enumerate(I):
        if not np.isfinite(c).all():
            continue
        b0 = float(np.clip(start.bias[k], 0.0, 1.0))
        t0 = float(np.clip(start.tau[k], 0.06, 1.9e4))
        x0 = [float(np.clip(c[0] - b0, 1e-3, 1.99)), np.log(t0), b0]
        r = least_squares(lambda p, c=c: p[0] * np.exp(-n / np.exp(p[1])) + p[2] - c, x0,
                          bounds=([0, np.log(0.05), 0], [2, np.log(2e4), 1]))
        out[k] = (np.exp(r.x[1]), r.x[2], r.x[0])
    return out
