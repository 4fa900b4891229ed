"""Size segregation of a bidisperse mixture in the flowing layer, on the split diffusion scheme.

The particle scheme for the advection-diffusion-segregation equations of Fan et al. (J. Fluid
Mech. 2014), derived in `docs/MODEL.md` ("Size segregation"): in the flowing layer of the
current rotation, large tracers drift up (along the free surface's normal `+y`) relative to
the mean flow with `w_l = S gdot (1 - c_l)`, small ones down with `w_s = -S gdot c_l`
(`gdot = 1/eps^2`, `S` the segregation length), on top of the Fickian diffusion `D` of
`effects.splitting`; nothing segregates or diffuses in the bulk.

It is the split scheme `S(h/2) A(h) S(h) ... A(h) S(h/2)` with the diffusion operator `S(c)`
replaced by a reflected drift-diffusion step: `y + sqrt(2 D c) xi_y + w_i c` (the same
Gaussian numbers, counter and stream as the split scheme), folded into the layer by the same
rule (`effects.boundaries.fold_into_layer_plane`: the free surface and the interface reflect
both fluxes). The exact advection and the bulk jump to the next layer entry are those of the
split scheme. With `S = 0` the drift is exactly 0: the numbers are the split scheme's,
bitwise with the same seed.

**The concentration.** At every grid time the layer tracers of the current rotation are
counted on `cells = (n_h, n_d)` cells: `n_h x n_h` squares of `(u, w)` over `[-1, 1]^2`
times `n_d` intervals of the relative depth `-y/delta`. A large tracer drifts with
`S gdot N_s / (N - 1)`, a small one with `-S gdot N_l / (N - 1)` (the fraction among the
*other* tracers of its cell): the displacements of a cell sum to zero exactly (equal and
opposite volume fluxes) and the mean flux is unbiased. The dilute limit
(`dilute="large"` or `"small"`: every tracer is of the dilute species) drifts with the
constant `+-S gdot` and needs no cells.

**Synchronous steps.** The drift couples the tracers, so the loop goes through the grid
times of a rotation one by one, for all tracers at once; a bulk tracer that jumped ahead
waits (its position at the grid times it skips is in the bulk, where nothing acts).

Species: `1` large, `0` small (`LARGE`, `SMALL`); a tracer never changes species.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from tumbler_ode import guard, progress
from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.effects import noise, splitting
from tumbler_ode.effects.boundaries import fold_into_layer_plane, reflect_half_ball

__all__ = [
    "LARGE",
    "SMALL",
    "DILUTE",
    "CELLS_DEFAULT",
    "MIN_PER_CELL",
    "SegregationResult",
    "ColumnResult",
    "gamma_dot",
    "peclet",
    "check_fractions",
    "check_segregation",
    "check_grid",
    "assign_species",
    "estimate",
    "period_map",
    "trajectory",
    "column",
    "logistic_profile",
    "exponential_profile",
    "segregation_index",
    "depth_profile",
    "shell_profile",
]

#: Species labels.
LARGE, SMALL = 1, 0
_PAD = -1
#: The dilute limits: `None` (two species of finite fractions), `"large"` (every tracer is a
#: large grain among small ones: `w = S gdot`), `"small"` (small among large: `w = -S gdot`).
DILUTE = (None, "large", "small")
#: Default cells `(n_h, n_d)`: horizontal squares per direction, depth intervals.
CELLS_DEFAULT = (6, 4)
#: Fewest tracers a layer cell must hold on average.
MIN_PER_CELL = 8
#: Cost of a tracer-period in split-scheme tracer-periods (the cell counts and the wait of
#: the bulk tracers), for the estimate: `validation/results/bench_segregation.json`
#: measures 1.13 at (45, 65) deg and 1.49 at (90, 90) deg (1.8 leaves a margin).
COST_FACTOR = 1.8
#: Tracers per compiled size (the array is padded to a multiple, so that nearby counts
#: share one program).
BATCH = splitting.BATCH

log = logging.getLogger("tumbler_ode.segregation")


def _report(text, loud, log_fn):
    progress.report(log, text, loud, log_fn)


class SegregationResult(NamedTuple):
    """Result of `period_map` or `trajectory` (NumPy).

    - `points`: positions `(..., 3)` (`trajectory`: `(periods + 1, ..., 3)`);
    - `species`: the species of each tracer, `(...)` (`LARGE` = 1, `SMALL` = 0);
    - `layer_steps`: per tracer, drift-diffusion steps taken in a layer; `jumps`: exact
      bulk advances over several steps; `outside`: steps that ended outside the half ball
      (0 by construction);
    - `iterations`: synchronous grid steps in all; `steps`: grid steps per tracer;
    - `peclet`: the segregation Péclet numbers `S/(eps D)` of the z- and the x-rotation.
    """

    points: np.ndarray
    species: np.ndarray
    layer_steps: np.ndarray
    jumps: np.ndarray
    outside: np.ndarray
    iterations: int
    steps: int
    peclet: tuple[float, float]


class ColumnResult(NamedTuple):
    """Result of `column` (the 1-D layer of uniform depth).

    - `height`: final heights above the bottom over the depth, in `[0, 1]`, `(n,)`;
    - `species`: `(n,)`;
    - `edges`: the profile's bin edges in relative height `[0, 1]`;
    - `large`, `total`: tracer counts per bin summed over the sampled steps;
    - `profile`: `large / total` (`nan` in an empty bin);
    - `peclet`: `S gdot H / D`.
    """

    height: np.ndarray
    species: np.ndarray
    edges: np.ndarray
    large: np.ndarray
    total: np.ndarray
    profile: np.ndarray
    peclet: float


# --------------------------------------------------------------------------------------
# Numbers of the model
# --------------------------------------------------------------------------------------


def gamma_dot(eps: float) -> float:
    """The layer's shear rate `d(udot)/dy = 1/eps^2` (units of omega)."""
    return 1.0 / float(eps) ** 2


def peclet(S: float, D: float, eps: float) -> float:
    """Segregation Péclet number `S gdot delta_0 / D = S / (eps D)` (`inf` for `D = 0 < S`,
    0 for `S = 0`)."""
    S, D, eps = float(S), float(D), float(eps)
    if S == 0.0:
        return 0.0
    return math.inf if D == 0.0 else S / (eps * D)


# --------------------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------------------


def check_fractions(fractions) -> tuple[float, float]:
    """`(phi_large, phi_small)`, each in `(0, 1)`, summing to 1 (within `1e-9`)."""
    try:
        vals = [float(v) for v in fractions]
    except (TypeError, ValueError):
        raise ValueError(f"fractions must be two volume fractions (large, small), got "
                         f"{fractions!r}") from None
    if len(vals) != 2:
        raise ValueError(f"fractions must be two volume fractions (large, small), got "
                         f"{len(vals)} values")
    for name, v in zip(("large", "small"), vals, strict=True):
        if not math.isfinite(v) or not 0.0 < v < 1.0:
            raise ValueError(f"volume fraction of the {name} species must be in (0, 1), "
                             f"got {v!r}")
    if abs(vals[0] + vals[1] - 1.0) > 1e-9:
        raise ValueError(f"volume fractions must sum to 1, got {vals[0]!r} + {vals[1]!r} = "
                         f"{vals[0] + vals[1]!r}")
    return vals[0], vals[1]


def _check_cells(cells) -> tuple[int, int]:
    try:
        n_h, n_d = cells
    except (TypeError, ValueError):
        raise ValueError(f"cells must be (horizontal cells per direction, depth cells), got "
                         f"{cells!r}") from None
    n_h = model.check_int(n_h, "cells[0] (horizontal cells per direction)", 1, 1000)
    n_d = model.check_int(n_d, "cells[1] (depth cells)", 1, 1000)
    if n_d < 2:
        raise ValueError(f"cells[1] (depth cells) must be at least 2: one depth cell cannot "
                         f"hold a profile, got {n_d}")
    return n_h, n_d


def check_segregation(S, D, fractions, cells, dilute) -> tuple[float, float, tuple, tuple]:
    """Validate `S` (finite, `>= 0`, tumbler radii), `D` (finite, `>= 0`), the fractions,
    the cells and the dilute choice; one-line `ValueError` naming the problem."""
    S = model.check_positive(S, "S (segregation length, tumbler radii)", allow_zero=True)
    D = model.check_positive(D, "D (diffusion coefficient, units of omega R^2)",
                             allow_zero=True)
    if dilute not in DILUTE:
        raise ValueError(f"dilute must be one of {DILUTE}, got {dilute!r}")
    fr = check_fractions(fractions)
    return float(S), float(D), fr, _check_cells(cells)


def _layer_cells(n_h: int, n_d: int) -> float:
    """Cells over the layer: the squares whose centre lies in the unit disk, times `n_d`."""
    c = (np.arange(n_h) + 0.5) / n_h * 2.0 - 1.0
    inside = int(np.sum(c[:, None] ** 2 + c[None, :] ** 2 < 1.0))
    return float(max(inside, 1) * n_d)


def check_grid(cells, n_tracers: int, eps: float) -> float:
    """The grid must fit the tracer count: the layer (the fraction `eps` of the half ball's
    volume) must hold at least `MIN_PER_CELL` tracers per cell on average. **Returns:** the
    mean tracers per layer cell."""
    n_h, n_d = _check_cells(cells)
    per = float(eps) * n_tracers / _layer_cells(n_h, n_d)
    if per < MIN_PER_CELL:
        need = int(math.ceil(MIN_PER_CELL * _layer_cells(n_h, n_d) / float(eps)))
        raise ValueError(f"cells {tuple(cells)} are too fine for {n_tracers} tracers: about "
                         f"{per:.2g} tracers per layer cell (eps = {float(eps):g}), needs at "
                         f"least {MIN_PER_CELL}: use at least {need} tracers or fewer cells")
    return per


def _check_drift_step(S, dt, protocol: Protocol, n_d: int):
    for name, eps, theta in (("eps_z", protocol.eps_z, protocol.theta_z),
                             ("eps_x", protocol.eps_x, protocol.theta_x)):
        eps, theta = float(np.asarray(eps)), float(np.asarray(theta))
        if theta > 0 and S * gamma_dot(eps) * dt > eps / n_d:
            raise ValueError(f"the drift per step S/{name}^2 * dt = "
                             f"{S * gamma_dot(eps) * dt:.3g} is longer than a depth cell "
                             f"{name}/{n_d} = {eps / n_d:.3g}: lower dt or S, or use fewer "
                             "depth cells")


def assign_species(n: int, fractions=(0.5, 0.5), key: int = 0) -> np.ndarray:
    """Species of `n` tracers: exactly `round(phi_large n)` large ones (`LARGE`) at random
    places (a permutation from the seed `key`), the rest small. **Returns:** `int8 (n,)`."""
    n = model.check_int(n, "n (tracers)", 0)
    phi, _ = check_fractions(fractions)
    key = model.check_int(key, "seed", 0)
    sp = np.zeros(n, np.int8)
    nl = int(round(phi * n))
    order = np.random.default_rng([int(key), 25]).permutation(n)
    sp[order[:nl]] = LARGE
    return sp


def _check_species(species, n: int) -> np.ndarray:
    sp = np.asarray(species)
    if sp.shape != (n,) and sp.size != n:
        raise ValueError(f"species must have one entry per tracer ({n}), got shape "
                         f"{sp.shape}")
    sp = sp.reshape(-1)
    if sp.dtype.kind not in "biu" or not np.all((sp == 0) | (sp == 1)):
        raise ValueError("species must hold 1 (large) or 0 (small) for every tracer")
    return sp.astype(np.int8)


# --------------------------------------------------------------------------------------
# The kernel (JAX, arrays of shape (B,))
# --------------------------------------------------------------------------------------


def _cell_of(u, y, w, d, n_h, n_d):
    ih = jnp.clip(jnp.floor((u + 1.0) * (0.5 * n_h)), 0, n_h - 1).astype(jnp.int32)
    jh = jnp.clip(jnp.floor((w + 1.0) * (0.5 * n_h)), 0, n_h - 1).astype(jnp.int32)
    t = -y / jnp.where(d > 0, d, 1.0)
    kd = jnp.clip(jnp.floor(t * n_d), 0, n_d - 1).astype(jnp.int32)
    return (ih * n_h + jh) * n_d + kd


def _velocity(u, y, w, sp, act, eps, sg, n_h, n_d, dilute):
    """The segregation velocity (along `+y`) of the tracers where `act`: the leave-one-out
    cell rule (module docstring), or `+-sg` in a dilute limit (`dilute`: a traced code,
    0 none, 1 large, 2 small)."""
    real = act & (sp >= 0)
    nc = n_h * n_h * n_d
    d = model.delta_plane(u, w, eps)
    cell = jnp.where(real, _cell_of(u, y, w, d, n_h, n_d), nc)
    big = sp == LARGE
    tot = jnp.zeros(nc + 1).at[cell].add(1.0)
    nl = jnp.zeros(nc + 1).at[cell].add(jnp.where(big, 1.0, 0.0))
    N, L = tot[cell], nl[cell]
    den = N - 1.0
    v = jnp.where(big, N - L, -L) / jnp.where(den > 0, den, 1.0)
    v = jnp.where(den > 0, v, 0.0)
    v = jnp.where(dilute == 1, 1.0, jnp.where(dilute == 2, -1.0, v))
    return jnp.where(real, sg * v, 0.0)


def _dilute_code(dilute) -> int:
    return DILUTE.index(dilute)


def _drift(u, y, w, dy, active, eps):
    """`G`: the segregation drift `dy` along `y`, folded into the layer (the same mirrors as
    the diffusion step: no flux through the free surface or the interface), for the tracers
    where `active`. With `dy = 0` it changes nothing."""
    u1, y1, w1, _ = fold_into_layer_plane(u, y + dy, w, eps)
    return (jnp.where(active, u1, u), jnp.where(active, y1, y), jnp.where(active, w1, w))


def _diffuse(u, y, w, seeds, counter, var, active, eps):
    """The split scheme's diffusion step in the layer (`splitting.diffusion_step`: the same
    numbers, the same boundary rule)."""
    return splitting.diffusion_step(u, y, w, seeds, counter, var, active, eps, False)[:3]


def _kick(u, y, w, seeds, counter, var, dy, active, eps):
    """The layer operator over one (half) step: the drift `G`, then the diffusion step."""
    u, y, w = _drift(u, y, w, dy, active, eps)
    return _diffuse(u, y, w, seeds, counter, var, active, eps)


def _outside(u, y, w):
    return (u * u + y * y + w * w > 1.0 + 1e-12) | (y > 0.0)


def _rotation(u, y, w, seeds, sp, rot, stats, eps, theta, D, S, n, *, n_h, n_d, dilute):
    """One rotation in `n` synchronous grid steps (`n` traced; 0: no rotation)."""
    h = jnp.where(n > 0, theta / jnp.maximum(n, 1), 0.0)
    sg = S / (eps * eps)
    t_layer = eps * jnp.pi
    nl, nj, no, it = stats

    def cond(c):
        return c[4] < n

    def body(c):
        u, y, w, k, j, nl, nj, it = c
        now = k == j
        act = now & model.in_layer_plane(u, y, w, eps)
        frac = jnp.where(j == 0, 0.5, 1.0)
        var = 2.0 * D * h * frac
        v = _velocity(u, y, w, sp, act, eps, sg, n_h, n_d, dilute)
        u, y, w = _kick(u, y, w, seeds, rot + k.astype(jnp.uint64), var, v * (h * frac), act,
                        eps)
        o = exact.orbit_plane(u, y, w, eps)
        m = jnp.where(now, splitting.bulk_jump(o, h, k, n, t_layer), 0)
        u1, y1 = exact.advance_plane(o, w, eps, m * h)
        u, y = jnp.where(now, u1, u), jnp.where(now, y1, y)
        return (u, y, w, k + m, j + 1, nl + act, nj + (now & (m > 1)), it + 1)

    k0 = jnp.zeros(u.shape, jnp.int64)
    u, y, w, k, _, nl, nj, it = jax.lax.while_loop(
        cond, body, (u, y, w, k0, jnp.zeros((), jnp.int64), nl, nj, it))
    act = (n > 0) & model.in_layer_plane(u, y, w, eps)
    v = _velocity(u, y, w, sp, act, eps, sg, n_h, n_d, dilute)
    u, y, w = _kick(u, y, w, seeds, rot + k.astype(jnp.uint64), D * h, v * (0.5 * h), act,
                    eps)
    return u, y, w, (nl + act, nj, no + _outside(u, y, w), it)


@functools.partial(jax.jit, static_argnames=("periods", "record", "n_h", "n_d"))
def _run(x, y, z, seeds, sp, eps_r, theta_r, n_r, is_x, D, S, first, *, periods, record,
         n_h, n_d, dilute):
    """`periods` periods as a scan over rotations (the layout of `splitting`)."""

    def plane(u, y, w, rot, stats, j):
        return _rotation(u, y, w, seeds, sp, rot, stats, eps_r[j], theta_r[j], D, S, n_r[j],
                         n_h=n_h, n_d=n_d, dilute=dilute)

    return splitting.scan_rotations(plane, x, y, z, is_x, first, periods=periods,
                                    record=record)


# --------------------------------------------------------------------------------------
# Estimate and the public functions
# --------------------------------------------------------------------------------------


def _key(key):
    if isinstance(key, bool | np.bool_) or not isinstance(key, int | np.integer) or key < 0:
        if isinstance(key, jax.Array) and jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
            return key
        raise ValueError(f"seed must be a whole number >= 0 or a jax PRNG key, got {key!r}")
    return jax.random.key(int(key))


def estimate(n_tracers: int, protocol: Protocol, periods: int, dt: float,
             record: bool = False) -> guard.Estimate:
    """What a run costs before it starts: the split scheme's estimate for the padded tracer
    count (every tracer takes every grid step) times `COST_FACTOR`."""
    padded = -(-int(n_tracers) // BATCH) * BATCH if n_tracers else 0
    e = splitting.estimate(padded, protocol, periods, dt, record)
    return guard.Estimate(maps=e.maps * COST_FACTOR, memory=e.memory, method="split",
                          what=e.what)


def _integrate(points, protocol, periods, species, fractions, S, D, cells, dilute, key, dt,
               first_period, record, log_fn, max_seconds):
    S, D, fractions, (n_h, n_d) = check_segregation(S, D, fractions, cells, dilute)
    exact.check_protocol(points, protocol, periods)
    first_period = model.check_int(first_period, "first_period", 0)
    D, dt = splitting.check_options(D, "layer", dt)
    splitting.check_step(dt, protocol)
    _check_drift_step(S, dt, protocol, n_d)
    pts = np.asarray(points, dtype=np.float64)
    lead = pts.shape[:-1]
    N = pts.size // 3
    if N > splitting.MAX_TRACERS:
        raise guard.CostError(f"refused: {N:.3g} tracers, more than "
                              f"{splitting.MAX_TRACERS:.3g} in one call; "
                              f"{estimate(N, protocol, periods, dt).text()}")
    if species is None:
        sp = assign_species(N, fractions, key if isinstance(key, int | np.integer) else 0)
    else:
        sp = _check_species(species, N)
    if dilute is None and S > 0:
        for eps, theta in ((protocol.eps_z, protocol.theta_z),
                           (protocol.eps_x, protocol.theta_x)):
            if float(theta) > 0:
                check_grid((n_h, n_d), N, float(eps))
    flat = pts.reshape(-1, 3)
    fx, fy, fz, _ = reflect_half_ball(*(jnp.asarray(flat[:, i]) for i in range(3)))
    flat = np.stack([np.asarray(fx), np.asarray(fy), np.asarray(fz)], -1)
    est = estimate(N, protocol, periods, dt, record)
    lim = splitting.MAX_SECONDS if max_seconds is None else float(max_seconds)
    if est.seconds > lim:
        raise guard.CostError(f"refused: {N} tracers x {periods} periods would take "
                              f"longer than {guard.format_seconds(lim)}; {est.text()}")
    est.refuse_if_too_big("tracers")
    loud = est.seconds > splitting.VERBOSE_S
    pe = (peclet(S, D, protocol.eps_z), peclet(S, D, protocol.eps_x))
    _report(f"segregation (S={S:g}, D={D:g}, Pe_s={pe[0]:.3g}/{pe[1]:.3g}, fractions="
            f"{fractions[0]:g}/{fractions[1]:g}, cells={n_h}x{n_h}x{n_d}, dilute={dilute}, "
            f"dt={dt:g}): {N} tracers x {periods} periods; {est.text()}", loud, log_fn)
    n_z, n_x, eps_r, theta_r, n_r, is_x = splitting.rotation_arrays(protocol, dt)
    f64 = functools.partial(jnp.asarray, dtype=jnp.float64)
    # one array of all tracers (the cells couple them), padded to a multiple of BATCH with
    # points at rest in the bulk that carry no species (they are never counted)
    B = max(BATCH, -(-N // BATCH) * BATCH)
    pad = np.zeros((B - N, 3)) + np.array([0.0, -0.5, 0.0])
    q = jnp.asarray(np.concatenate([flat, pad]))
    spj = jnp.asarray(np.concatenate([sp, np.full(B - N, _PAD, np.int8)]))
    seeds = noise.stream_keys(_key(key), B, 0)
    traj = [flat[None]] if record else None
    block = periods if not loud else max(1, periods // 10)
    st_acc = None
    p0 = 0
    # a bar on a terminal; lines with rate and time left in a log (and to log_fn)
    bar = progress.bar(periods, desc="segregation", unit="period", enabled=loud,
                       stream=None if log_fn is None else progress.LineStream(log_fn))
    try:
        while p0 < periods:
            np_ = min(block, periods - p0)
            res, st = _run(q[:, 0], q[:, 1], q[:, 2], seeds, spj, eps_r, theta_r, n_r, is_x,
                           f64(D), f64(S), jnp.int64(first_period + p0), periods=np_,
                           record=record, n_h=n_h, n_d=n_d, dilute=jnp.int32(_dilute_code(dilute)))
            if record:
                res = np.asarray(res)                       # (np_, B, 3)
                traj.append(res[:, :N])
                q = jnp.asarray(res[-1])
            else:
                q = res
            st_acc = splitting.add_stats(st_acc, st)
            p0 += np_
            if bar is not None:
                bar.update(np_)
    finally:
        if bar is not None:
            bar.close()
    if st_acc is None:
        z = np.zeros(B, np.int64)
        st_acc = (z, z, z, np.zeros((), np.int64))
    nl, nj, no = (np.asarray(s)[:N].reshape(lead) for s in st_acc[:3])
    if record:
        out = np.concatenate(traj, axis=0).reshape((periods + 1,) + lead + (3,))
    else:
        out = np.asarray(q)[:N].reshape(lead + (3,))
    return SegregationResult(out, sp.reshape(lead), nl, nj, no, int(st_acc[3]),
                             periods * (n_z + n_x), pe)


def period_map(points, protocol: Protocol, periods: int = 1, *, S, D, species=None,
               fractions=(0.5, 0.5), cells=CELLS_DEFAULT, dilute: str | None = None, key=0,
               dt: float = splitting.DT_DEFAULT, first_period: int = 0,
               log_fn: Callable[[str], object] | None = None,
               max_seconds: float | None = None) -> SegregationResult:
    """`periods` periods of the blinking protocol with Fickian diffusion `D` and size
    segregation `S` in the flowing layer.

    **Arguments:**

    - `points`: array `(..., 3)` in the half ball.
    - `protocol`: the `Protocol` (angles in radians).
    - `periods`: whole number `>= 0`.
    - `S`: segregation length `>= 0` (tumbler radii; `w = S/eps^2` at most).
    - `D`: diffusion coefficient `>= 0` in the layer (units of `omega R^2`).
    - `species`: `1` (large) or `0` (small) per tracer; default: `assign_species` with
      `fractions` and the seed `key`.
    - `fractions`: `(phi_large, phi_small)` in `(0, 1)`, summing to 1.
    - `cells`: `(n_h, n_d)`, the concentration's cells in the layer (see the module
      docstring); at least `MIN_PER_CELL` tracers per layer cell on average.
    - `dilute`: `None`, `"large"` or `"small"` (every tracer is of the dilute species).
    - `key`: a seed (int `>= 0`) or a jax PRNG key (the split scheme's streams).
    - `dt`, `first_period`, `log_fn`, `max_seconds`: as in `splitting.period_map`.

    **Returns:** a `SegregationResult` (NumPy).

    **Raises:** `ValueError` (one line) for bad input; `guard.CostError` for a run too big.
    """
    return _integrate(points, protocol, periods, species, fractions, S, D, cells, dilute, key,
                      dt, first_period, False, log_fn, max_seconds)


def trajectory(points, protocol: Protocol, periods: int, *, S, D, species=None,
               fractions=(0.5, 0.5), cells=CELLS_DEFAULT, dilute: str | None = None, key=0,
               dt: float = splitting.DT_DEFAULT, first_period: int = 0,
               log_fn: Callable[[str], object] | None = None,
               max_seconds: float | None = None) -> SegregationResult:
    """`period_map` keeping the points after every period: `points` of shape
    `(periods + 1, ..., 3)` (index 0: the input); bitwise the numbers of `period_map`."""
    return _integrate(points, protocol, periods, species, fractions, S, D, cells, dilute, key,
                      dt, first_period, True, log_fn, max_seconds)


# --------------------------------------------------------------------------------------
# The 1-D layer of uniform depth (the analytic check)
# --------------------------------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("n", "burn", "n_d", "bins"))
def _run_column(y, seeds, sp, eps, D, S, h, *, n, burn, n_d, bins, dilute):
    zero = jnp.zeros_like(y)
    sg = S / (eps * eps)
    act = sp >= 0

    def step(c, k):
        y, nl, nt = c
        v = _velocity(zero, y, zero, sp, act, eps, sg, 1, n_d, dilute)
        _, y1, _, _ = fold_into_layer_plane(zero, y + v * h, zero, eps)
        xi = noise.normals3(seeds, k)[0]
        _, y1, _, _ = fold_into_layer_plane(zero, y1 + jnp.sqrt(2.0 * D * h) * xi[:, 1], zero,
                                            eps)
        b = jnp.clip(jnp.floor((1.0 + y1 / eps) * bins), 0, bins - 1).astype(jnp.int32)
        on = k >= burn
        nl = nl + jnp.where(on, jnp.zeros(bins).at[b].add(jnp.where(sp == LARGE, 1.0, 0.0)),
                            0.0)
        nt = nt + jnp.where(on, jnp.zeros(bins).at[b].add(1.0), 0.0)
        return (y1, nl, nt), None

    (y, nl, nt), _ = jax.lax.scan(step, (y, jnp.zeros(bins), jnp.zeros(bins)),
                                  jnp.arange(n, dtype=jnp.uint64))
    return y, nl, nt


def column(n_tracers: int, *, S, D, time: float, fractions=(0.5, 0.5), eps: float = 0.15,
           depth_cells: int = 8, dilute: str | None = None, dt: float = 1e-3,
           sample_from: float = 0.5, bins: int = 10, key=0) -> ColumnResult:
    """The 1-D check: tracers in a layer of uniform depth `H = eps` (the centre column of
    the flowing layer, shear rate `1/eps^2`) with reflecting top and bottom and no
    variation along the flow; the same drift-diffusion step, cell rule and fold as the
    tumbler's scheme (`depth_cells` cells in depth), pure in `y`. Starts uniform and mixed;
    the profile is counted in `bins` equal bins of height, summed over the steps after
    `sample_from * time`.

    **Returns:** a `ColumnResult`; compare its `profile` with `logistic_profile` (or
    `exponential_profile` in a dilute limit).
    """
    S, D, fractions, (_, n_d) = check_segregation(S, D, fractions, (1, depth_cells), dilute)
    n = model.check_int(n_tracers, "n_tracers", 2)
    eps = float(model.check_eps(eps))
    time = model.check_positive(time, "time")
    dt = model.check_positive(dt, "dt")
    bins = model.check_int(bins, "bins", 1)
    if dilute is None and S > 0 and n / n_d < MIN_PER_CELL:
        raise ValueError(f"{depth_cells} depth cells are too fine for {n} tracers: "
                         f"{n / n_d:.2g} per cell, needs at least {MIN_PER_CELL}")
    steps = max(1, int(math.ceil(time / dt)))
    h = time / steps
    _report(f"segregation column (S={S:g}, D={D:g}, Pe_s={peclet(S, D, eps):.3g}, "
            f"{depth_cells} depth cells, dilute={dilute}): {n} tracers x {steps} steps; "
            f"estimate: {n * steps:.3g} tracer-steps, time ~"
            f"{guard.format_seconds(1.0 + n * steps / guard.RATES['split'])}", False, None)
    burn = int(steps * float(sample_from))
    rng = np.random.default_rng([model.check_int(key, "seed", 0), 1])
    y0 = -eps * rng.random(n)
    sp = assign_species(n, fractions, key)
    seeds = noise.stream_keys(_key(key), n, 0)
    y, nl, nt = _run_column(jnp.asarray(y0), seeds, jnp.asarray(sp), jnp.float64(eps),
                            jnp.float64(D), jnp.float64(S), jnp.float64(h), n=steps,
                            burn=burn, n_d=n_d, bins=bins,
                            dilute=jnp.int32(_dilute_code(dilute)))
    nl, nt = np.asarray(nl), np.asarray(nt)
    with np.errstate(invalid="ignore", divide="ignore"):
        prof = np.where(nt > 0, nl / np.where(nt > 0, nt, 1), np.nan)
    pe = peclet(S, D, eps)
    return ColumnResult(1.0 + np.asarray(y) / eps, sp, np.linspace(0.0, 1.0, bins + 1), nl,
                        nt, prof, pe)


def _softplus(x):
    return np.logaddexp(0.0, x)


def logistic_profile(edges, phi_large: float, P: float) -> np.ndarray:
    """The steady profile `c(n) = 1/(1 + exp(-P (n - n_0)))` (height `n` in units of the
    depth, `P = S gdot H / D`, `n_0` from the mean `phi_large`), averaged over each bin of
    `edges` in `[0, 1]`. `P = 0`: the uniform `phi_large`."""
    e = np.asarray(edges, dtype=np.float64)
    phi = float(phi_large)
    if P == 0:
        return np.full(len(e) - 1, phi)
    # exp(-P n0) = (exp(P phi) - 1) / (exp(P) - exp(P phi)), in logs
    a = P * phi + np.log(-np.expm1(-P * phi))           # log(exp(P phi) - 1)
    b = P + np.log(-np.expm1(P * phi - P))              # log(exp(P) - exp(P phi))
    n0 = -(a - b) / P
    return (_softplus(P * (e[1:] - n0)) - _softplus(P * (e[:-1] - n0))) / (P * np.diff(e))


def exponential_profile(edges, P: float) -> np.ndarray:
    """The dilute limit's steady density `P exp(P n) / (exp(P) - 1)` (normalised to mean 1
    over `[0, 1]`; `P < 0` for small grains among large), averaged over each bin."""
    e = np.asarray(edges, dtype=np.float64)
    if P == 0:
        return np.ones(len(e) - 1)
    return np.expm1(P * e[1:] - P * e[:-1]) * np.exp(P * e[:-1]) / np.expm1(P) / np.diff(e)


# --------------------------------------------------------------------------------------
# Measures
# --------------------------------------------------------------------------------------


def _bins_half_ball(points, kr: int, ky: int, kphi: int) -> np.ndarray:
    """Equal-volume bins of the half ball: `r^3`, `y/r` and the longitude in equal
    intervals."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    r = np.linalg.norm(p, axis=1)
    ir = np.clip((r ** 3 * kr).astype(int), 0, kr - 1)
    c = np.where(r > 0, -p[:, 1] / np.where(r > 0, r, 1.0), 0.0)
    iy = np.clip((c * ky).astype(int), 0, ky - 1)
    ph = (np.arctan2(p[:, 2], p[:, 0]) + np.pi) / (2 * np.pi)
    ip = np.clip((ph * kphi).astype(int), 0, kphi - 1)
    return (ir * ky + iy) * kphi + ip


def segregation_index(points, species, kr: int = 4, ky: int = 4, kphi: int = 8
                      ) -> tuple[float, float]:
    """The segregation index: the variance of `c_l` over `kr x ky x kphi` equal-volume bins
    of the half ball (weighted by the bins' tracer counts), divided by its fully segregated
    value `phi (1 - phi)` (`phi` the large fraction of all tracers): 0 mixed, 1 every bin
    pure. **Returns:** `(index, floor)`, the floor being the expected index of randomly
    mixed tracers (`(bins - 1)/(n - 1)`, the finite-sample variance)."""
    sp = np.asarray(species).reshape(-1)
    b = _bins_half_ball(points, kr, ky, kphi)
    nb = kr * ky * kphi
    tot = np.bincount(b, minlength=nb).astype(float)
    big = np.bincount(b, weights=(sp == LARGE).astype(float), minlength=nb)
    n = tot.sum()
    phi = big.sum() / n
    if phi in (0.0, 1.0):
        raise ValueError("the segregation index needs tracers of both species")
    ok = tot > 0
    c = big[ok] / tot[ok]
    var = float(np.sum(tot[ok] * (c - phi) ** 2) / n)
    return var / (phi * (1 - phi)), (int(ok.sum()) - 1) / (n - 1)


def depth_profile(points, species, eps: float, axis: str = "x", bins: int = 6
                  ) -> tuple[np.ndarray, np.ndarray]:
    """`c_l` against relative depth `-y/delta` in the flowing layer of the rotation about
    `axis` (`bins` equal intervals of `[0, 1)`, 0 the free surface). **Returns:**
    `(c_l per bin, tracers per bin)` (`nan` where empty)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    sp = np.asarray(species).reshape(-1)
    d = np.asarray(model.delta(p, axis, eps))
    inl = p[:, 1] > -d
    t = -p[inl, 1] / d[inl]
    i = np.clip((t * bins).astype(int), 0, bins - 1)
    tot = np.bincount(i, minlength=bins).astype(float)
    big = np.bincount(i, weights=(sp[inl] == LARGE).astype(float), minlength=bins)
    with np.errstate(invalid="ignore"):
        return np.where(tot > 0, big / np.where(tot > 0, tot, 1), np.nan), tot


def shell_profile(points, species, eps: float, bins: int = 8
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`c_l` against the shell label `Rbar` (`shells.shell_label`; bins equal in
    `Rbar^3`). **Returns:** `(edges in Rbar, c_l per bin, tracers per bin)`."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    sp = np.asarray(species).reshape(-1)
    lab = np.asarray(shells.shell_label(p, eps))
    i = np.clip((lab ** 3 * bins).astype(int), 0, bins - 1)
    tot = np.bincount(i, minlength=bins).astype(float)
    big = np.bincount(i, weights=(sp == LARGE).astype(float), minlength=bins)
    edges = np.linspace(0.0, 1.0, bins + 1) ** (1.0 / 3.0)
    with np.errstate(invalid="ignore"):
        return edges, np.where(tot > 0, big / np.where(tot > 0, tot, 1), np.nan), tot
