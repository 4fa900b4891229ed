"""Fickian collisional diffusion by Strang splitting: exact advection, reflected Gaussian steps.

The particle scheme for `dc/dt + v.grad c = div(D grad c)` with `D` piecewise constant
(`docs/MODEL.md`, "Fickian diffusion"): `D` in the flowing layer of the current rotation and 0
in its bulk (`where="layer"`), or `D` everywhere (`where="everywhere"`), or `D` in the layer
and `0 < D_bulk != D` in the bulk (the skew interface rule, `boundaries.skew_step`: every
tracer diffuses, no bulk jump). Each rotation by
`theta` is cut into `n = ceil(theta / dt)` steps of `h = theta / n`, and one tracer's map is

    S(h/2) A(h) S(h) A(h) ... S(h) A(h) S(h/2)

(Strang splitting with the two half steps between advections merged), where

- `A(h)` is the exact advection by the closed form (`core.exact.advance_plane`): volume
  preserving, no step error;
- `S(c)` is the diffusion operator over the time `c`: a Gaussian step `sqrt(2 D c) xi`
  folded back into the region and accepted with the Metropolis probability that makes it
  reversible for the uniform density (`effects.boundaries`): into the layer of the current
  rotation (the free surface and the interface `y = -delta` reflect the diffusive flux)
  with `where="layer"`, where a bulk tracer does not move; into the half ball (free surface
  and wall) with `where="everywhere"`.

S is in detailed balance with the uniform density (tested). The model's advection A keeps
the density `1 - eps^2` in the layer and 1 in the bulk, not the uniform one (its layer and
bulk fluxes differ by that factor; `docs/MODEL.md`, "Fickian diffusion"), so with
`where="layer"` the scheme keeps that density: the layer holds 0.147 of the tracers at
`eps = 0.15`, not 0.15.

**The cheap part.** With `D = 0` in the bulk nothing acts on a bulk tracer but `A`, and
`A(h)^m = A(m h)`: a bulk tracer goes to the first grid time after its next layer entry (or
to the end of the rotation) in one exact step, `m = floor((T - s) / h) + 1` steps at once
(`s` its phase, `T` its orbit period). A layer tracer takes one step at a time. Since
`h < eps*pi` (refused otherwise) the grid time after the entry lies inside the layer. The
loop runs until every tracer has reached the end of the rotation.

**Randomness.** Tracer `i` (of the flattened points) draws from the stream keyed by
`fold_in(key, i)` (`jax.random`); the Gaussians of step `k` (`0..n`, the last one the
closing half step) of rotation `m` (`2 * period + 0/1`) are `effects.noise.normals3` at the
counter `m 2^32 + k` (a counter hash: a threefry draw per step would cost more than the
step's advection). The same seed gives bitwise the same numbers whatever the batch, the
blocks of periods (`first_period`) or the entry point.

**Cost.** One loop iteration is one orbit evaluation, one exact advance, one Gaussian
draw and one fold, for all tracers of the batch at once; the loop runs as long as the
slowest tracer of the batch needs (about `n` iterations: some tracers, near the orbit
centres, spend most of the rotation in the layer). `validation/bench_diffusion.py`
measures the cost in exact periods.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable
from typing import NamedTuple, cast

import jax
import jax.numpy as jnp
import numpy as np

from tumbler_ode import guard, progress
from tumbler_ode.core import exact, model
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.effects import noise
from tumbler_ode.effects.boundaries import (
    half_ball_step,
    layer_step,
    reflect_half_ball,
    skew_step,
    stored,
)

__all__ = [
    "WHERE",
    "DT_DEFAULT",
    "DT_MAX",
    "MAX_TRACERS",
    "MAX_SECONDS",
    "SplitResult",
    "add_stats",
    "scan_rotations",
    "grid_steps",
    "rotation_arrays",
    "bulk_jump",
    "check_options",
    "check_bulk",
    "bulk_value",
    "interface_rule",
    "check_step",
    "check_count",
    "diffusion_step",
    "estimate",
    "period_map",
    "trajectory",
    "diffuse",
]

#: Where the diffusion acts: the flowing layer of the current rotation (bulk `D = 0`), or
#: everywhere with one value.
WHERE = ("layer", "everywhere")
#: Default step (radians of rotation).
DT_DEFAULT = 0.05
#: Largest step accepted before the protocol is known; with a protocol the step must also be
#: shorter than each rotation's layer passage `eps*pi`.
DT_MAX = 0.5
#: Largest tracer count accepted in one call.
MAX_TRACERS = 50_000_000
#: Runs estimated longer than this are refused (with the estimate) unless `max_seconds` says
#: otherwise.
MAX_SECONDS = 7 * 86400.0
#: Tracers per compiled batch (the batch is padded to it, so every call runs the same program).
BATCH = 4096
#: Counter offset between rotations (a rotation has fewer steps than this).
ROTATION_STRIDE = 2**32
#: Runs estimated longer than this print their estimate and progress on stderr as well as to
#: the logger.
VERBOSE_S = 10.0

log = logging.getLogger("tumbler_ode.diffusion")


def _report(text, loud, log_fn):
    progress.report(log, text, loud, log_fn)


class SplitResult(NamedTuple):
    """Result of `period_map`, `trajectory` or `diffuse` (NumPy).

    - `points`: positions, shape `(..., 3)` (`trajectory`: `(periods + 1, ..., 3)`);
    - `layer_steps`: per tracer, diffusion steps taken (in a layer with `where="layer"`);
    - `refused`: per tracer, diffusion steps refused by the Metropolis acceptance (the
      tracer stayed; rare unless the step is comparable to the layer depth);
    - `outside`: per tracer, steps that ended outside the half ball (0 by construction;
      checked in the loop);
    - `iterations`: loop iterations in all (each advances every unfinished tracer of a
      batch; the cost unit), summed over batches;
    - `steps`: grid steps per tracer in all.
    """

    points: np.ndarray
    layer_steps: np.ndarray
    refused: np.ndarray
    outside: np.ndarray
    iterations: int
    steps: int


# --------------------------------------------------------------------------------------
# The kernel (JAX, batched over tracers: arrays of shape (B,))
# --------------------------------------------------------------------------------------


def _kick(u, y, w, seeds, counter, var, active, eps, everywhere, var_bulk=None):
    """`S`: the reflected Gaussian step of variance `var = 2 D c` per coordinate for the
    tracers where `active` (`effects.boundaries`: Metropolis-accepted, exactly reversible
    for the uniform density); with `var_bulk` (the bulk's `2 D_B c`, `0 < D_B != D`) the
    two-region step `boundaries.skew_step` instead. **Returns:** `(u, y, w, refused)`."""
    xi, unif = noise.normals3(seeds, counter)
    one = jax.lax.stop_gradient(eps / eps)
    xi, unif = stored(one, xi, unif)
    s = jnp.sqrt(var)
    if var_bulk is not None:
        v = noise.second_uniform(seeds, counter)
        u1, y1, w1, ok = skew_step(u, y, w, xi, unif, v, s, jnp.sqrt(var_bulk), eps)
    elif everywhere:
        u1, y1, w1, ok = half_ball_step(u, y, w, xi, unif, s)
    else:
        u1, y1, w1, ok = layer_step(u, y, w, xi, unif, s, eps)
    ok = ok & active
    return stored(one, jnp.where(ok, u1, u), jnp.where(ok, y1, y), jnp.where(ok, w1, w)) + (
        active & ~ok & (var > 0),)


#: The diffusion operator `S` of one (half) step, for the effects built on this scheme
#: (`effects.segregation`): arguments `(u, y, w, seeds, counter, var, active, eps,
#: everywhere)`; its first three results are the new positions.
diffusion_step = _kick


def _outside(u, y, w):
    return (u * u + y * y + w * w > 1.0 + 1e-12) | (y > 0.0)


def bulk_jump(o, h, k, n, t_layer):
    """The grid steps a tracer takes at once: 1 in the layer; in the bulk, to the end of
    its bulk arc (`o.period - o.s` once `o.s` is past the layer passage), at least 1 and at
    most the steps left of the rotation (JAX, traced).

    **Arguments:**

    - `o`: the tracer's orbit state (`exact.orbit_plane`).
    - `h`: the grid step (radians of rotation); `k`, `n`: the steps taken and the steps of
      the rotation.
    - `t_layer`: the time of the layer passage, `eps * pi`.
    """
    te = jnp.where(o.s >= t_layer, o.period - o.s, 0.0)
    te = jnp.where(jnp.isfinite(te), te, 0.0)
    mb = jnp.floor(te / jnp.where(h > 0, h, 1.0)).astype(k.dtype) + 1
    return jnp.where(o.layer, 1, jnp.clip(mb, 1, n - k))


def _rotation(u, y, w, seeds, rot, stats, eps, theta, D, n, D_bulk=None, *, everywhere):
    """One rotation of the batch (plane coordinates) in `n` grid steps (`n` traced; 0: no
    rotation); `D_bulk` (traced, `0 < D_B != D`): the two-region step everywhere."""
    skew = D_bulk is not None
    everywhere = everywhere or skew
    h = jnp.where(n > 0, theta / jnp.maximum(n, 1), 0.0)
    t_layer = eps * jnp.pi
    nl, nj, no, it = stats

    def cond(c):
        return jnp.any(c[3] < n)

    def body(c):
        u, y, w, k, nl, nj, it = c
        running = k < n
        act = running & (everywhere | model.in_layer_plane(u, y, w, eps))
        c = h * jnp.where(k == 0, 0.5, 1.0)
        u, y, w, rf = _kick(u, y, w, seeds, rot + k.astype(jnp.uint64), 2.0 * D * c, act, eps,
                            everywhere, 2.0 * D_bulk * c if skew else None)
        o = exact.orbit_plane(u, y, w, eps)
        m = jnp.ones_like(k) if everywhere else bulk_jump(o, h, k, n, t_layer)
        m = jnp.where(running, m, 0)
        u1, y1 = exact.advance_plane(o, w, eps, m * h)
        u, y = jnp.where(running, u1, u), jnp.where(running, y1, y)
        return (u, y, w, k + m, nl + act, nj + rf, it + 1)

    k0 = jnp.zeros(u.shape, jnp.int64)
    u, y, w, k, nl, nj, it = jax.lax.while_loop(cond, body, (u, y, w, k0, nl, nj, it))
    act = (n > 0) & (everywhere | model.in_layer_plane(u, y, w, eps))
    u, y, w, rf = _kick(u, y, w, seeds, rot + k.astype(jnp.uint64), D * h, act, eps,
                        everywhere, D_bulk * h if skew else None)
    return u, y, w, (nl + act, nj + rf, no + _outside(u, y, w), it)


@functools.partial(jax.jit, static_argnames=("periods", "everywhere", "record"))
def _run(x, y, z, seeds, eps_r, theta_r, n_r, is_x, D, first, D_bulk=None, *, periods,
         everywhere, record):
    """`periods` periods as a scan over rotations (one compiled rotation for both axes):
    rotation `j` of a period has depth `eps_r[j]`, angle `theta_r[j]`, `n_r[j]` steps and
    is about x where `is_x[j]` (plane coordinates `(z, y, x)` instead of `(x, y, z)`)."""

    def plane(u, y, w, rot, stats, j):
        return _rotation(u, y, w, seeds, rot, stats, eps_r[j], theta_r[j], D, n_r[j], D_bulk,
                         everywhere=everywhere)

    return scan_rotations(plane, x, y, z, is_x, first, periods=periods, record=record)


def add_stats(acc, st):
    """The per-tracer counters of a block of periods (`st`, device arrays) added to those
    of the blocks before (`acc`, NumPy; `None` before the first)."""
    st = tuple(np.asarray(s) for s in st)
    return st if acc is None else tuple(a + s for a, s in zip(acc, st, strict=True))


def scan_rotations(plane, x, y, z, is_x, first, *, periods: int, record: bool):
    """`periods` periods as one `lax.scan` over the `2 * periods` rotations (traced inside
    the caller's jit): rotation `i` maps the plane coordinates `(u, y, w)` (`(x, y, z)`, or
    `(z, y, x)` where `is_x[i % 2]`) by `plane(u, y, w, rot, stats, i % 2)`, whose `rot` is
    the counter base of its random numbers (step `k` of rotation `m`: `m * 2^32 + k`) and
    `stats` the per-tracer counts `(layer steps, reflections, outside)` and the loop count.

    **Returns:** `(points, stats)`: the points after every period `(periods, ..., 3)` with
    `record`, else after the last `(..., 3)`."""

    def rotation(carry, i):
        x, y, z, stats = carry
        j = i % 2
        ax = is_x[j]
        u, w = jnp.where(ax, z, x), jnp.where(ax, x, z)
        rot = (2 * first + i).astype(jnp.uint64) * np.uint64(ROTATION_STRIDE)
        u, y, w, stats = plane(u, y, w, rot, stats, j)
        x, z = jnp.where(ax, w, u), jnp.where(ax, u, w)
        out = jnp.stack((x, y, z), -1) if record else None
        return (x, y, z, stats), out

    z0 = jnp.zeros(x.shape, jnp.int64)
    stats = (z0, z0, z0, jnp.zeros((), jnp.int64))
    (x, y, z, stats), qs = jax.lax.scan(rotation, (x, y, z, stats), jnp.arange(2 * periods))
    return (qs[1::2] if record else jnp.stack((x, y, z), -1)), stats


@functools.partial(jax.jit, static_argnames=("n",))
def _run_pure(x, y, z, seeds, t, D, D_bulk=None, eps=None, *, n):
    """Pure diffusion in the half ball for the time `t` in `n` steps (`S(h)^n`, the same
    kicks as `_kick`, Strang half steps not needed: no other operator); with `D_bulk` and
    `eps` the two-region step (`D` in the z-rotation's layer of depth `eps`)."""
    h = t / n

    def step(c, k):
        x, y, z = c
        act = jnp.ones(x.shape, bool)
        x, y, z, rf = _kick(x, y, z, seeds, k, 2.0 * D * h, act,
                            0.5 if eps is None else eps, True,
                            None if D_bulk is None else 2.0 * D_bulk * h)
        return (x, y, z), rf

    (x, y, z), rf = jax.lax.scan(step, (x, y, z), jnp.arange(n, dtype=jnp.uint64))
    return jnp.stack((x, y, z), -1), _outside(x, y, z), jnp.sum(rf, axis=0)


# --------------------------------------------------------------------------------------
# Checks, the estimate and the public functions
# --------------------------------------------------------------------------------------


def check_options(D, where, dt, D_bulk=0.0) -> tuple[float, float]:
    """Validate the diffusion coefficient (finite, `>= 0`), `where`, the step
    (`0 < dt <= DT_MAX`) and the bulk coefficient `D_bulk` (finite, `>= 0`; with
    `where="everywhere"` it must be 0 or `D`: `where` sets it); one-line `ValueError`
    naming the problem. **Returns:** `(D, dt)`."""
    D = model.check_positive(D, "D (diffusion coefficient, units of omega R^2)",
                             allow_zero=True)
    if where not in WHERE:
        raise ValueError(f"where must be one of {WHERE}, got {where!r}")
    check_bulk(D_bulk, D, where)
    dt = model.check_positive(dt, "dt (step, radians of rotation)")
    if dt > DT_MAX:
        raise ValueError(f"dt must be at most {DT_MAX:g} radians (a layer passage takes "
                         f"eps*pi), got {dt!r}")
    return float(D), float(dt)


def check_bulk(D_bulk, D, where) -> float:
    """The bulk's diffusion coefficient: finite, `>= 0`; with `where="everywhere"` 0 (the
    default) or `D`. One-line `ValueError`. **Returns:** it as a float."""
    if isinstance(D_bulk, bool | np.bool_):
        raise ValueError(f"D_bulk (bulk diffusion coefficient) must be a finite number >= 0,"
                         f" got {D_bulk!r}")
    D_bulk = float(model.check_positive(D_bulk, "D_bulk (bulk diffusion coefficient, units "
                                                "of omega R^2)", allow_zero=True))
    if D_bulk > 0.0 and float(D) == 0.0:
        raise ValueError(f"D_bulk={D_bulk!r} needs D > 0 in the layer (the two-region rule "
                         f"divides by sqrt(D)), got D=0")
    if where == "everywhere" and D_bulk not in (0.0, float(D)):
        raise ValueError(f"D_bulk={D_bulk!r} conflicts with where='everywhere' (D_bulk = D "
                         f"= {float(D)!r} there): give where='layer' with D_bulk")
    return D_bulk


def bulk_value(D, where, D_bulk) -> float:
    """The bulk's coefficient that `D`, `where` and `D_bulk` say: `D` with
    `where="everywhere"`, else `D_bulk`."""
    return float(D) if where == "everywhere" else float(D_bulk)


def interface_rule(D, where, D_bulk) -> str:
    """Which step the scheme takes: `"layer"` (bulk 0: the layer step, the interface
    reflects), `"everywhere"` (one value: the half-ball step) or `"skew"` (`0 < D_B != D`:
    `boundaries.skew_step`)."""
    Db = bulk_value(D, where, D_bulk)
    if Db == 0.0:
        return "layer"
    return "everywhere" if Db == float(D) else "skew"


def check_step(dt, protocol: Protocol):
    """The step must be shorter than the layer passage `eps*pi` of each rotation that turns
    (the bulk jump lands inside the layer only then)."""
    for name, eps, theta in (("eps_z", protocol.eps_z, protocol.theta_z),
                             ("eps_x", protocol.eps_x, protocol.theta_x)):
        passage = math.pi * float(cast(float, eps))
        if float(cast(float, theta)) > 0 and dt >= passage:
            raise ValueError(f"dt must be shorter than the layer passage {name}*pi = "
                             f"{passage:.4g} (time units 1/omega), got {dt!r}")


def grid_steps(theta, dt) -> int:
    """Grid steps of a rotation by `theta` at step `dt` (0 for no rotation, else >= 1)."""
    theta = float(theta)
    return 0 if theta == 0.0 else max(1, int(math.ceil(theta / dt - 1e-12)))


def rotation_arrays(protocol: Protocol, dt):
    """The two rotations of `protocol` in its order, as the inputs of `scan_rotations`.

    **Arguments:**

    - `protocol`: the blinking protocol (its order, depths and angles).
    - `dt`: the largest grid step (radians of rotation; `grid_steps`).

    **Returns:** `(n_z, n_x, eps_r, theta_r, n_r, is_x)`: the grid steps of the z- and the
    x-rotation (`grid_steps`), then per rotation in the protocol's order its depth, angle,
    steps and whether it is about x (JAX arrays)."""
    n_z, n_x = grid_steps(protocol.theta_z, dt), grid_steps(protocol.theta_x, dt)
    f64 = functools.partial(jnp.asarray, dtype=jnp.float64)
    zx = protocol.order == "zx"
    eps_r = f64([protocol.eps_z, protocol.eps_x] if zx else [protocol.eps_x, protocol.eps_z])
    theta_r = f64([protocol.theta_z, protocol.theta_x] if zx else
                  [protocol.theta_x, protocol.theta_z])
    n_r = jnp.asarray([n_z, n_x] if zx else [n_x, n_z], jnp.int64)
    is_x = jnp.asarray([False, True] if zx else [True, False])
    return n_z, n_x, eps_r, theta_r, n_r, is_x


def _key(key):
    if isinstance(key, bool | np.bool_):
        raise ValueError(f"seed must be a whole number >= 0 or a jax PRNG key, got {key!r}")
    if isinstance(key, int | np.integer):
        if key < 0:
            raise ValueError(f"seed must be a whole number >= 0 or a jax PRNG key, got {key!r}")
        return jax.random.key(int(key))
    if isinstance(key, jax.Array) and jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return key
    raise ValueError(f"seed must be a whole number >= 0 or a jax PRNG key, got {key!r}")


#: Stated cost of one loop iteration per tracer (seconds, 2 loaded cores), from
#: `validation/results/bench_diffusion.json`; orders of magnitude, for the estimate only.
SECONDS_PER_TRACER_ITERATION = 4e-7


def estimate(n_tracers: int, protocol: Protocol, periods: int, dt: float,
             record: bool = False) -> guard.Estimate:
    """What a run costs before it starts: loop iterations (about the grid steps: the
    slowest tracer of a batch sets them) times the stated rate, and the memory of the
    points (and of the trajectory with `record`)."""
    steps = periods * (grid_steps(protocol.theta_z, dt) + grid_steps(protocol.theta_x, dt))
    work = float(n_tracers) * steps
    mem = 8.0 * 3 * n_tracers * ((periods + 1) if record else 2) + 200.0 * min(n_tracers, BATCH)
    return guard.Estimate(maps=work, memory=mem, method="split",
                          what=f"{n_tracers} tracers x {periods + 1 if record else 1} x 3 "
                               "float64")


def check_count(shape, protocol: Protocol, periods: int, dt: float) -> int:
    """Refuse an absurd tracer count (more than `MAX_TRACERS`) from the points' shape, before
    they are read, with the run's estimate (`guard.CostError`, one line). Returns the count."""
    n = int(np.prod(shape[:-1])) if len(shape) else 0
    if n > MAX_TRACERS:
        raise guard.CostError(f"refused: {n:.3g} tracers, more than {MAX_TRACERS:.3g} in one "
                              f"call (split the tracers into several runs); "
                              f"{estimate(n, protocol, periods, dt).text()}")
    return n


def _prepare(points, protocol, periods, D, where, dt, first_period, D_bulk):
    exact.check_protocol(None, protocol, periods)
    first_period = model.check_int(first_period, "first_period", 0)
    D, dt = check_options(D, where, dt, D_bulk)
    check_step(dt, protocol)
    check_count(np.shape(points), protocol, periods, dt)
    model.check_points(points)
    pts = np.asarray(points, dtype=np.float64)
    return pts, D, dt, first_period


def _integrate(points, protocol, periods, D, where, key, dt, first_period, record, log_fn,
               max_seconds, D_bulk=0.0):
    pts, D, dt, first_period = _prepare(points, protocol, periods, D, where, dt, first_period,
                                        D_bulk)
    rule = interface_rule(D, where, D_bulk)
    Db = bulk_value(D, where, D_bulk)
    lead = pts.shape[:-1]
    flat = pts.reshape(-1, 3)
    # points a rounding error outside the half ball (accepted by check_points) are put back
    fx, fy, fz, _ = reflect_half_ball(*(jnp.asarray(flat[:, i]) for i in range(3)))
    flat = np.stack([np.asarray(fx), np.asarray(fy), np.asarray(fz)], -1)
    N = flat.shape[0]
    est = estimate(N, protocol, periods, dt, record)
    lim = MAX_SECONDS if max_seconds is None else float(max_seconds)
    if est.seconds > lim:
        raise guard.CostError(f"refused: {N} tracers x {periods} periods would take "
                              f"longer than {guard.format_seconds(lim)}; {est.text()}")
    est.refuse_if_too_big("tracers")
    loud = est.seconds > VERBOSE_S
    bulk = f", D_bulk={Db:g} (skew interface)" if rule == "skew" else ""
    _report(f"diffusion (split, D={D:g}, where={where}{bulk}, dt={dt:g}): {N} tracers x "
            f"{periods} periods; {est.text()}", loud, log_fn)
    n_z, n_x, eps_r, theta_r, n_r, is_x = rotation_arrays(protocol, dt)
    base = _key(key)
    f64 = functools.partial(jnp.asarray, dtype=jnp.float64)
    outs, stats = [], []
    # batches of BATCH tracers (the last one padded with a point at rest in the bulk), and
    # blocks of periods so that progress can be shown; the keys depend on the tracer's
    # index and the period's index only, so the blocking does not change the numbers
    nb = max(1, -(-N // BATCH))
    block = periods if not loud else max(1, periods // 10)
    # a bar on a terminal; lines with rate and time left in a log (and to log_fn)
    bar = progress.bar(N * periods, desc="diffusion (split)", unit="tracer-period",
                       enabled=loud,
                       stream=None if log_fn is None else progress.LineStream(log_fn))
    try:
        for b in range(nb):
            sl = slice(b * BATCH, min(N, (b + 1) * BATCH))
            chunk = flat[sl]
            m = chunk.shape[0]
            pad = np.zeros((BATCH - m, 3)) + np.array([0.0, -0.5, 0.0]) if N > BATCH else \
                np.zeros((0, 3))
            chunk = np.concatenate([chunk, pad])
            seeds = noise.stream_keys(base, chunk.shape[0], b * BATCH)
            q = jnp.asarray(chunk)
            traj = [chunk[None]] if record else None
            st_acc = None
            p0 = 0
            while p0 < periods or (periods == 0 and p0 == 0):
                np_ = min(block, periods - p0)
                if np_ == 0:
                    break
                res, st = _run(q[:, 0], q[:, 1], q[:, 2], seeds, eps_r, theta_r, n_r, is_x,
                               f64(D), jnp.int64(first_period + p0),
                               f64(Db) if rule == "skew" else None, periods=np_,
                               everywhere=(rule == "everywhere"), record=record)
                if record:
                    res = np.swapaxes(np.asarray(res), 0, 1)        # (B, np_, 3)
                    traj.append(np.swapaxes(res, 0, 1))
                    q = jnp.asarray(res[:, -1])
                else:
                    q = res
                st_acc = add_stats(st_acc, st)
                p0 += np_
                if bar is not None:
                    bar.update(m * np_)
            if st_acc is None:
                z = np.zeros(chunk.shape[0], np.int64)
                st_acc = (z, z, z, np.zeros((), np.int64))
            if record:
                outs.append(np.concatenate(traj, axis=0)[:, :m])
            else:
                outs.append(np.asarray(q)[:m])
            stats.append(tuple(s[:m] if np.ndim(s) else s for s in st_acc))
    finally:
        if bar is not None:
            bar.close()
    steps = periods * (n_z + n_x)
    nl = np.concatenate([s[0] for s in stats]).reshape(lead)
    nj = np.concatenate([s[1] for s in stats]).reshape(lead)
    no = np.concatenate([s[2] for s in stats]).reshape(lead)
    it = int(sum(int(s[3]) for s in stats))
    if record:
        q = np.concatenate(outs, axis=1).reshape((periods + 1,) + lead + (3,))
    else:
        q = np.concatenate(outs, axis=0).reshape(lead + (3,))
    return SplitResult(q, nl, nj, no, it, steps)


def period_map(points, protocol: Protocol, periods: int = 1, *, D, where: str = "layer",
               key=0, dt: float = DT_DEFAULT, first_period: int = 0,
               log_fn: Callable[[str], object] | None = None,
               max_seconds: float | None = None, D_bulk: float = 0.0) -> SplitResult:
    """`periods` periods of the blinking protocol with Fickian diffusion of coefficient `D`.

    **Arguments:**

    - `points`: array `(..., 3)` in the half ball.
    - `protocol`: the `Protocol` (angles in radians).
    - `periods`: whole number `>= 0`.
    - `D`: diffusion coefficient `>= 0` (units of `omega R^2`; `Pe = 1/D`).
    - `where`: `"layer"` (`D` in the flowing layer of the current rotation, `D_bulk` in
      its bulk; with `D_bulk = 0` the interface reflects the diffusive flux) or
      `"everywhere"` (`D` in the bulk too).
    - `key`: a seed (int `>= 0`) or a jax PRNG key (module docstring: how it is folded).
    - `dt`: step (radians of rotation), shorter than each layer passage `eps*pi`; each
      rotation takes `ceil(theta/dt)` equal steps.
    - `first_period`: index of the first period in the random stream (a run streamed in
      blocks draws the same numbers as one call).
    - `log_fn`: where the estimate and progress lines go besides the logger
      `tumbler_ode.diffusion` (default: stderr for runs estimated over `VERBOSE_S`).
    - `max_seconds`: refuse runs estimated longer (default `MAX_SECONDS`).
    - `D_bulk`: the bulk's diffusion coefficient `>= 0` with `where="layer"` (default 0);
      `0 < D_bulk != D` takes the two-region step (`boundaries.skew_step`: the skew
      interface rule, `docs/MODEL.md`), every tracer diffusing (no bulk jump).

    **Returns:** a `SplitResult` (NumPy).

    **Raises:** `ValueError` (one line) for bad input; `tumbler_ode.guard.CostError` (a
    `ValueError`, with the estimate) for a run too big.
    """
    return _integrate(points, protocol, periods, D, where, key, dt, first_period, False,
                      log_fn, max_seconds, D_bulk)


def trajectory(points, protocol: Protocol, periods: int, *, D, where: str = "layer",
               key=0, dt: float = DT_DEFAULT, first_period: int = 0,
               log_fn: Callable[[str], object] | None = None,
               max_seconds: float | None = None, D_bulk: float = 0.0) -> SplitResult:
    """`period_map` keeping the points after every period: `points` of the result has shape
    `(periods + 1, ..., 3)` (index 0: the input); bitwise the numbers of `period_map`."""
    return _integrate(points, protocol, periods, D, where, key, dt, first_period, True,
                      log_fn, max_seconds, D_bulk)


def diffuse(points, time: float, *, D, key=0, dt: float = DT_DEFAULT,
            D_bulk: float | None = None, eps: float | None = None) -> SplitResult:
    """Pure diffusion (no flow) for the time `time` in the half ball, reflected at the free
    surface and the wall: `S(h)^n`, `h = time / ceil(time / dt)` (the analytic checks);
    `D` everywhere, or, with `D_bulk` and `eps`, `D` in the flowing layer of depth `eps` of
    the z-rotation (`-eps sqrt(1 - x^2 - z^2) < y`) and `D_bulk > 0` in its bulk (the
    two-region step `boundaries.skew_step`).

    **Returns:** a `SplitResult` (`layer_steps` the steps).
    """
    model.check_points(points)
    time = model.check_positive(time, "time", allow_zero=True)
    D, dt = check_options(D, "everywhere", dt)
    if (D_bulk is None) != (eps is None):
        raise ValueError("diffuse takes D_bulk and eps together (two regions) or neither")
    if D_bulk is not None:
        D_bulk = check_bulk(D_bulk, D, "layer")
        if D_bulk == 0.0 or D == 0.0:
            raise ValueError(f"diffuse with two regions needs D > 0 and D_bulk > 0, got "
                             f"D={D!r}, D_bulk={D_bulk!r}")
        eps = model.check_eps(eps)
    pts = np.asarray(points, dtype=np.float64)
    lead = pts.shape[:-1]
    flat = pts.reshape(-1, 3)
    n = grid_steps(time, dt)
    z = np.zeros(lead, np.int64)
    if n == 0:
        return SplitResult(pts.copy(), z, z, z, 0, 0)
    seeds = noise.stream_keys(_key(key), flat.shape[0])
    q, out, rf = _run_pure(jnp.asarray(flat[:, 0]), jnp.asarray(flat[:, 1]),
                           jnp.asarray(flat[:, 2]), seeds, jnp.float64(time), jnp.float64(D),
                           None if D_bulk is None else jnp.float64(D_bulk),
                           None if eps is None else jnp.float64(eps), n=n)
    return SplitResult(np.asarray(q).reshape(lead + (3,)), z + n,
                       np.asarray(rf).reshape(lead).astype(np.int64),
                       np.asarray(out).reshape(lead).astype(np.int64), n, n)
