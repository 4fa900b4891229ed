"""Collisional diffusion: isotropic Brownian motion added to the piecewise field (SDE).

Each rotation of the blinking protocol is the Itô SDE

    dX = v(X) dt + sqrt(2 D(X)) dW,      D(X) = D in the flowing layer of that rotation
                                          (where="layer") or everywhere (where="everywhere"),

with `v` the piecewise field of `tumbler_ode.core.model.velocity_plane` and `W` a
three-dimensional Brownian motion, integrated with a fixed step by a diffrax SDE solver on
`MultiTerm(ODETerm(v), ControlTerm(sqrt(2 D) I, tree))`. Units: lengths in tumbler radii,
time in 1/omega (a rotation by `theta` takes the time `theta`), so `D` is in units of
`omega R^2`. The Péclet number (`peclet`) is `Pe = U delta_0 / D = 1 / D` with the layer
depth at the centre `delta_0 = eps` and the free-surface speed there `U = delta_0/eps^2 =
1/eps` (equivalently the layer's shear rate `1/eps^2` times `delta_0^2`): the same for every
`eps`.

What the integrator does, step by step (every tracer, every step of size
`h = theta / ceil(theta / dt)`):

1. **Brownian path.** One `diffrax.VirtualBrownianTree` per tracer and rotation, on
   `[0, theta]` with tolerance `tol` (default `h`), keyed by
   `fold_in(fold_in(key, tracer index), rotation index)`: a run is reproducible (the same
   key and points give the same numbers, and the same paths in any batch; a batch of
   another size may differ in the last bit, as a vmapped program of another width may
   round differently: measured, 1 ulp in 1 of 570 coordinates), and the same path can be
   evaluated with a finer step (`dt` down to `tol`: the convergence study does this).
2. **Region and step.** The region (layer `y > -delta` or bulk) is taken at the start of
   the step and held fixed for it (drift and noise amplitude), as the deterministic
   integrator holds it for a segment.
3. **Event location at `y = -delta`.** If the step ends in the other region, the crossing
   time is located on the same Brownian path: `t_c` is the root of the linear interpolant
   of the boundary function `g = y + delta` (`model.boundary_plane`, the signed
   continuation past the wall) between the step's ends; the step is redone as a step in
   the old region from `t0` to `t_c` and a step in the new region from `t_c` to `t1`, both
   with the tree's increments over those sub-intervals.
4. **Reflection.** A point that ends above the free surface is mirrored in it
   (`y -> -|y|`), then a point outside the ball is mirrored in the sphere (`r -> 2 - r`
   along its radius). The result lies in the half ball exactly (the mirror in `y` keeps
   `r`, the radial one keeps the sign of `y`); the loop checks it after every step and
   counts violations (`DiffusionResult.outside`, 0 by construction; the tests assert it).

Solvers (`SOLVERS`): `"euler"` (Euler–Maruyama, Itô), `"heun"` (stochastic Heun,
Stratonovich, the same as Itô for noise that is constant in each region), `"sea"`,
`"shark"`, `"sra1"` (diffrax's additive-noise schemes). With the region held fixed over a
step the noise is additive within the step, so the strong orders on a smooth sub-problem
(no region change, no reflection) are those of additive noise (`STRONG_ORDER`): 1 for
Euler–Maruyama (its Milstein correction vanishes), Heun and SEA; 1.5 for ShARK and SRA1.
At a region change or a reflection the solution is not smooth and the order drops (the
validation measures both).

`form="fickian"` (the default) reads `where="layer"` as `div(D grad c)` with `D = 0` in the
bulk (`docs/MODEL.md`, "Fickian diffusion"): each step is the solver's drift step (the
crossing located on it), then, at the grid time that ends the step, the step's Brownian
increment as the reflected, Metropolis-accepted layer step of `effects.boundaries` for a
tracer that is in the layer then (the interface and the free surface reflect it). The
uniform state is stationary up to step errors (tested). `form="ito"` is the Itô
convention with a diffusivity that jumps at `y = -delta` (items 1-4 above): a tracer
diffuses while its step starts in the layer; its stationary density is `~ 1/D`, so without
flow the layer drains into the bulk (kept as a named option). `where="everywhere"` has no
such subtlety (pure diffusion then relaxes to the uniform distribution; the validation
tests it).

Cost: the Brownian tree dominates (each evaluation descends `log2(theta / tol)` levels of
random splits); `validation/bench_diffusion.py` measures the cost per tracer-period against
the exact map, `validation/bench_diffusion_weak.py` the weak error against the cost, beside
the split scheme's. Every run states its estimate (`estimate_seconds`) to the logger
`tumbler_ode.diffusion`; runs estimated longer than `VERBOSE_S` also on stderr, with
progress (`tumbler_ode.progress`: a bar on a terminal, a line every ~15 s otherwise).
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable
from typing import NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from tumbler_ode import guard, progress
from tumbler_ode.core import exact, model
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.effects import splitting
from tumbler_ode.effects.boundaries import layer_step, skew_step

__all__ = [
    "SOLVERS",
    "STRONG_ORDER",
    "WHERE",
    "FORMS",
    "DiffusionResult",
    "peclet",
    "diffusivity",
    "period_map",
    "trajectory",
    "diffuse",
    "estimate_seconds",
    "reflect",
]

#: Solver names -> (diffrax solver class, Lévy area the tree must provide).
SOLVERS = {
    "euler": (diffrax.Euler, diffrax.BrownianIncrement),
    "heun": (diffrax.Heun, diffrax.BrownianIncrement),
    "sea": (diffrax.SEA, diffrax.SpaceTimeLevyArea),
    "shark": (diffrax.ShARK, diffrax.SpaceTimeLevyArea),
    "sra1": (diffrax.SRA1, diffrax.SpaceTimeLevyArea),
}

#: Stated strong orders for additive noise and a smooth drift (diffrax's documentation;
#: Euler–Maruyama: Kloeden & Platen, Thm 10.2.2 with the Milstein term zero). For
#: multiplicative noise Euler–Maruyama has order 0.5; the model's noise is additive within
#: each region.
STRONG_ORDER = {"euler": 1.0, "heun": 1.0, "sea": 1.0, "shark": 1.5, "sra1": 1.5}

#: Where the Brownian motion acts.
WHERE = ("layer", "everywhere")

#: The two readings of the SDE with a diffusivity that jumps at the interface: "fickian"
#: (`div(D grad c)`, the interface reflecting for the noise; uniform state stationary) and
#: "ito" (`Laplacian(D c)`, the noise of the step's start; stationary density ~ 1/D,
#: draining the layer: kept as a named option). With `where="everywhere"` they coincide.
FORMS = ("fickian", "ito")

#: Largest accepted step (a layer passage takes `eps*pi`; the step should resolve it).
DT_MAX = 0.5
#: Stated cost of one step of one tracer (seconds, on 2 loaded cores), for the estimate
#: only: `validation/bench_diffusion_weak.py` measures it (the Fickian form at dt 0.01).
SECONDS_PER_TRACER_STEP = 5e-6
#: Stated compilation time of a run (seconds), for the estimate only.
COMPILE_S = 20.0
#: Runs estimated longer than this (compilation aside) print their estimate and progress on
#: stderr (a bar on a terminal, a line every ~15 s in a log: `tumbler_ode.progress`) besides
#: the logger.
VERBOSE_S = 10.0

log = logging.getLogger("tumbler_ode.diffusion")


def _report(text, loud, log_fn):
    progress.report(log, text, loud, log_fn)


class DiffusionResult(NamedTuple):
    """Result of `period_map`, `trajectory` or `diffuse` (NumPy).

    - `points`: positions, shape `(..., 3)` (`trajectory`: `(periods + 1, ..., 3)`);
    - `crossings`: per tracer, steps in which a layer/bulk crossing was located;
    - `reflections`: per tracer, steps that ended outside the half ball and were reflected;
    - `outside`: per tracer, steps that ended outside the half ball *after* the reflection
      (0 by construction: the check in the loop);
    - `layer_fraction`: per tracer, the fraction of steps that started in a flowing layer;
    - `steps`: steps per tracer in all (an int; the cost unit).
    """

    points: np.ndarray
    crossings: np.ndarray
    reflections: np.ndarray
    outside: np.ndarray
    layer_fraction: np.ndarray
    steps: int


def peclet(D):
    """Péclet number `Pe = U delta_0 / D = 1/D` (module docstring); `D = 0` gives `inf`."""
    D = model.check_positive(D, "D", allow_zero=True)
    return math.inf if D == 0 else 1.0 / D


def diffusivity(Pe):
    """The `D` of a Péclet number: `D = 1/Pe` (`Pe = inf` gives 0)."""
    if model.check_scalar(Pe, "Pe") == math.inf:
        return 0.0
    Pe = model.check_positive(Pe, "Pe")
    return 1.0 / Pe


# --------------------------------------------------------------------------------------
# The per-tracer core (JAX)
# --------------------------------------------------------------------------------------


def reflect(p):
    """Mirror a point (shape `(..., 3)`) into the half ball: first in the free surface
    (`y -> -|y|`), then in the sphere along its radius (`r -> 2 - r`, clamped at 0).

    **Returns:** `(points, reflected)` (JAX arrays; `reflected` is boolean of shape `(...)`).
    """
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    up = y > 0
    y = -jnp.abs(y)
    r = jnp.sqrt(x * x + y * y + z * z)
    out = r > 1.0
    s = jnp.where(out, jnp.maximum(2.0 - r, 0.0) / jnp.where(out, r, 1.0), 1.0)
    return jnp.stack((x * s, y * s, z * s), axis=-1), up | out


def _outside(p):
    r2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
    return (r2 > 1.0 + 1e-12) | (p[1] > 0.0)


def _plane(p, axis):
    return (p[0], p[1], p[2]) if axis == "z" else (p[2], p[1], p[0])


def _unplane(u, y, w, axis):
    return jnp.stack((u, y, w) if axis == "z" else (w, y, u))


class _Increment(diffrax.AbstractPath):
    """The Brownian increment of one (sub)step, taken from the tree once and handed to the
    solver (its `evaluate` returns it whatever the times): the tree is then evaluated once
    per grid time (in one batched call) and once per located crossing, instead of at both
    ends of every solver step. Used for the solvers that need no Lévy area."""

    dW: jax.Array
    t0: jax.Array  # type: ignore[misc]  # diffrax's stubs: AbstractVar as ClassVar
    t1: jax.Array  # type: ignore[misc]  # diffrax's stubs: AbstractVar as ClassVar

    def evaluate(self, t0, t1=None, left=True, use_levy=False):
        del t0, t1, left, use_levy
        return self.dW


def _terms(axis, eps, D_layer, D_bulk, advect, control):
    def drift(t, p, layer):
        if not advect:
            return jnp.zeros_like(p)
        u, y, w = _plane(p, axis)
        du, dy, dw = model.velocity_plane(u, y, w, eps, layer=layer, continued=True)
        return _unplane(du, dy, dw, axis)

    def noise(t, p, layer):
        return jnp.sqrt(2.0 * jnp.where(layer, D_layer, D_bulk)) * jnp.eye(3, dtype=p.dtype)

    return diffrax.MultiTerm(diffrax.ODETerm(drift), diffrax.ControlTerm(noise, control))


def _brownian_tree(t1, tol, key, levy_area):
    return diffrax.VirtualBrownianTree(0.0, t1, tol=tol, shape=(3,), key=key,
                                       levy_area=levy_area)


def _solver_step(solver, terms, t0, t1, p, layer):
    st = solver.init(terms, t0, t1, p, layer)
    return solver.step(terms, t0, t1, p, layer, st, False)[0]


def _layer_noise(q_det, dW, dt, D, axis, eps, unif):
    """The Fickian noise of one (sub)step in the layer, after its deterministic part
    `q_det`: the Brownian increment `sqrt(2 D) dW` as the reflected, Metropolis-accepted
    Gaussian step of `effects.boundaries.layer_step` (the interface and the free surface
    reflect it; the rule of the splitting). A deterministic part already outside the layer
    (an exit located a rounding error late) takes no noise."""
    u, y, w = _plane(q_det, axis)
    inl = model.in_layer_plane(u, y, w, eps)
    dt = jnp.maximum(dt, 1e-300)
    u1, y1, w1, _ = layer_step(u, y, w, dW / jnp.sqrt(dt), unif, jnp.sqrt(2.0 * D * dt), eps)
    return jnp.where(inl, _unplane(u1, y1, w1, axis), q_det)


def _two_region_noise(q_det, dW, dt, D, D_bulk, axis, eps, unif, v):
    """The Fickian noise of one step with `0 < D_bulk != D`: every tracer takes the
    increment as the two-region step `boundaries.skew_step` (the skew interface rule of the
    splitting; `v` the uniform of its switch)."""
    u, y, w = _plane(q_det, axis)
    dt = jnp.maximum(dt, 1e-300)
    u1, y1, w1, _ = skew_step(u, y, w, dW / jnp.sqrt(dt), unif, v, jnp.sqrt(2.0 * D * dt),
                              jnp.sqrt(2.0 * D_bulk * dt), eps)
    return _unplane(u1, y1, w1, axis)


def _rotation(p, stats, key, *, axis, eps, theta, n, tol, D_layer, D_bulk, solver_name,
              advect, locate, do_reflect, fickian=False, skew=False):
    """One rotation (or, with `advect=False`, a stretch of pure diffusion of duration
    `theta`) of one tracer `p` (shape `(3,)`) in `n` fixed steps."""
    cls, levy = SOLVERS[solver_name]
    solver = cls()
    h = theta / n
    tree = _brownian_tree(theta, tol, key, levy)
    plain = levy is diffrax.BrownianIncrement
    if plain:
        # W on the step grid, in one batched evaluation of the tree
        tk = jnp.minimum(jnp.arange(n + 1) * h, theta)
        W = jax.vmap(tree.evaluate)(tk)
        W = W.at[0].set(0.0)
        tree_terms = None
    else:
        W = jnp.zeros((n + 1, 3))
        tree_terms = _terms(axis, eps, D_layer, D_bulk, advect, tree)

    def sub(t0, t1, q, layer, dW):
        if plain:
            terms = _terms(axis, eps, D_layer, D_bulk, advect, _Increment(dW, t0, t1))
        else:
            terms = tree_terms
        return _solver_step(solver, terms, t0, t1, q, layer)

    def drift_step(t0, t1, q, layer):
        # the solver on the drift alone (a zero noise coefficient on the same control)
        control = _Increment(jnp.zeros(3), t0, t1) if plain else tree
        terms = _terms(axis, eps, 0.0, 0.0, advect, control)
        return _solver_step(solver, terms, t0, t1, q, layer)

    def region(q):
        u, y, w = _plane(q, axis)
        return model.in_layer_plane(u, y, w, eps), model.boundary_plane(u, y, w, eps)

    def step(carry, k):
        q, (nc, nr, no, nl) = carry
        t0 = k * h
        t1 = jnp.where(k == n - 1, theta, t0 + h)
        W0, W1 = W[k], W[k + 1]
        layer0, g0 = region(q)
        dW = (W1 - W0) if plain else tree.evaluate(t0, t1)
        q1 = sub(t0, t1, q, layer0, dW)
        crossed = jnp.zeros((), bool)
        if fickian and advect:
            # div(D grad c) with D = 0 in the bulk, as a Lie splitting of each step: the
            # solver takes the drift (the noise would couple to the layer's shear inside the
            # step and escape the reflection), with the layer/bulk crossing located on the
            # deterministic step; then, at the grid time t1, a tracer that is in the layer
            # takes the step's Brownian increment as the reflected, Metropolis-accepted step
            # of the splitting (the interface reflects it). The noise acts at grid times on
            # every tracer that is in the layer then, never at a located crossing: a
            # crossing point lies on the interface, where the reflected step is one-sided
            # (it pushes into the layer), and noise applied there selectively moves exiting
            # tracers up the layer, onto the streamlines of outer shells (docs/MODEL.md,
            # "Fickian diffusion": the outward bias this avoids)
            unif = jax.random.uniform(jax.random.fold_in(key, n + 1 + k), dtype=jnp.float64)
            q_det = drift_step(t0, t1, q, layer0)
            layer1, g1 = region(q_det)
            crossed = layer1 != layer0
            den = jnp.where(crossed, g0 - g1, 1.0)
            alpha = jnp.clip(jnp.where(crossed, g0 / den, 1.0), 0.0, 1.0)
            tc = t0 + alpha * (t1 - t0)
            qa = drift_step(t0, tc, q, layer0)
            qb = drift_step(tc, t1, qa, ~layer0)
            q_end = jnp.where(crossed, qb, q_det)
            if skew:
                v = jax.random.uniform(jax.random.fold_in(key, 2 * n + 2 + k),
                                       dtype=jnp.float64)
                q1 = _two_region_noise(q_end, dW, t1 - t0, D_layer, D_bulk, axis, eps, unif,
                                       v)
            else:
                q1 = _layer_noise(q_end, dW, t1 - t0, D_layer, axis, eps, unif)
        elif locate and advect:
            layer1, g1 = region(q1)
            crossed = layer1 != layer0
            den = jnp.where(crossed, g0 - g1, 1.0)
            alpha = jnp.clip(jnp.where(crossed, g0 / den, 1.0), 0.0, 1.0)
            tc = t0 + alpha * (t1 - t0)
            Wc = tree.evaluate(tc) if plain else W0
            qa = sub(t0, tc, q, layer0, Wc - W0)
            qb = sub(tc, t1, qa, ~layer0, W1 - Wc)
            q1 = jnp.where(crossed, qb, q1)
        # do_reflect: True, or a traced boolean (free diffusion for the convergence study)
        qr, refl = reflect(q1)
        refl = refl & do_reflect
        q1 = jnp.where(refl, qr, q1)
        out = _outside(q1) & do_reflect
        return (q1, (nc + crossed, nr + refl, no + out, nl + layer0)), None

    (p, stats), _ = jax.lax.scan(step, (p, stats), jnp.arange(n))
    return p, stats


def _zero_stats():
    z = jnp.zeros((), jnp.int64)
    return (z, z, z, z)


@functools.partial(jax.jit, static_argnames=(
    "order", "n_z", "n_x", "periods", "solver_name", "locate", "record", "fickian", "skew"))
def _run(points, keys, eps_z, eps_x, theta_z, theta_x, D, D_bulk, tol_z, tol_x, first, *,
         order, n_z, n_x, periods, solver_name, locate, record, fickian=False, skew=False):
    specs = {"z": (eps_z, theta_z, n_z, tol_z), "x": (eps_x, theta_x, n_x, tol_x)}
    axes = ("z", "x") if order == "zx" else ("x", "z")

    def one(p, key):
        def period(carry, k):
            q, stats = carry
            for j, axis in enumerate(axes):
                eps, theta, n, tol = specs[axis]
                if n == 0:
                    continue
                rkey = jax.random.fold_in(key, 2 * (first + k) + j)
                q, stats = _rotation(q, stats, rkey, axis=axis, eps=eps, theta=theta, n=n,
                                     tol=tol, D_layer=D, D_bulk=D_bulk,
                                     solver_name=solver_name, advect=True, locate=locate,
                                     do_reflect=True, fickian=fickian, skew=skew)
            return (q, stats), (q if record else None)

        (q, stats), qs = jax.lax.scan(period, (p, _zero_stats()), jnp.arange(periods))
        return (qs if record else q), stats

    return jax.vmap(one)(points, keys)


@functools.partial(jax.jit, static_argnames=("n", "solver_name"))
def _run_pure(points, keys, t, D, tol, do_reflect, *, n, solver_name):
    def one(p, key):
        return _rotation(p, _zero_stats(), key, axis="z", eps=0.5, theta=t, n=n, tol=tol,
                         D_layer=D, D_bulk=D, solver_name=solver_name, advect=False,
                         locate=False, do_reflect=do_reflect)

    return jax.vmap(one)(points, keys)


# --------------------------------------------------------------------------------------
# Input checks and the public functions
# --------------------------------------------------------------------------------------


def _key(key):
    if isinstance(key, bool | np.bool_):
        raise ValueError(f"key must be a whole number (a seed) or a jax PRNG key, got {key!r}")
    if isinstance(key, int | np.integer):
        if key < 0:
            raise ValueError(f"key must be a seed >= 0 or a jax PRNG key, got {key!r}")
        return jax.random.key(int(key))
    if isinstance(key, jax.Array):
        if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
            return key
        if key.shape == (2,) and key.dtype == jnp.uint32:
            return jax.random.wrap_key_data(key)
    raise ValueError(f"key must be a whole number (a seed) or a jax PRNG key, got {key!r}")


def _tracer_keys(key, n):
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n))


def _check_options(D, where, solver, dt, tol, form="fickian", D_bulk=0.0):
    if form not in FORMS:
        raise ValueError(f"form must be one of {FORMS}, got {form!r}")
    D = model.check_positive(D, "D", allow_zero=True)
    if where not in WHERE:
        raise ValueError(f"where must be one of {WHERE}, got {where!r}")
    splitting.check_bulk(D_bulk, D, where)
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {tuple(SOLVERS)}, got {solver!r}")
    dt = model.check_positive(dt, "dt")
    if dt > DT_MAX:
        raise ValueError(f"dt must be at most {DT_MAX:g} (a layer passage takes eps*pi), "
                         f"got {dt!r}")
    if tol is not None:
        tol = model.check_positive(tol, "tol")
    return float(D), float(dt), tol


def _steps(theta, dt):
    theta = float(theta)
    return 0 if theta == 0.0 else max(1, int(math.ceil(theta / dt - 1e-12)))


def _tol(theta, n, tol):
    if n == 0:
        return 1.0
    h = float(theta) / n
    if tol is not None and tol > h:
        raise ValueError(f"tol must be at most the step (here {h:.6g}), got {tol!r}")
    return h if tol is None else float(tol)


def estimate_seconds(n_tracers: int, protocol: Protocol, periods: int, dt: float) -> float:
    """What a run costs before it starts, in seconds: tracer-steps (`ceil(theta/dt)` per
    rotation) times `SECONDS_PER_TRACER_STEP`, plus the compilation (`COMPILE_S`). An order
    of magnitude, not a promise (the machine's load changes it several-fold)."""
    steps = int(periods) * (_steps(protocol.theta_z, dt) + _steps(protocol.theta_x, dt))
    return COMPILE_S + float(n_tracers) * steps * SECONDS_PER_TRACER_STEP


def _integrate(points, protocol, periods, D, where, key, solver, dt, tol, locate, record,
               first_period=0, form="fickian", log_fn=None, D_bulk=0.0):
    exact.check_protocol(points, protocol, periods)
    first_period = model.check_int(first_period, "first_period", 0)
    D, dt, tol = _check_options(D, where, solver, dt, tol, form, D_bulk)
    rule = splitting.interface_rule(D, where, D_bulk)
    Db = splitting.bulk_value(D, where, D_bulk)
    pts = np.asarray(points, dtype=np.float64)
    lead = pts.shape[:-1]
    flat = pts.reshape(-1, 3)
    # points a rounding error outside the half ball (accepted by check_points) are put back
    flat = np.asarray(reflect(jnp.asarray(flat))[0])
    N = flat.shape[0]
    periods = int(periods)
    n_z, n_x = _steps(protocol.theta_z, dt), _steps(protocol.theta_x, dt)
    est = estimate_seconds(N, protocol, periods, dt)
    loud = est - COMPILE_S > VERBOSE_S
    work = float(N) * periods * (n_z + n_x)
    bulk = f", D_bulk={Db:g}" if rule == "skew" else ""
    _report(f"diffusion (sde {solver}, {form}, D={D:g}, where={where}{bulk}, dt={dt:g}): {N} "
            f"tracers x {periods} periods; estimate: {work:.3g} tracer-steps, time "
            f"~{guard.format_seconds(est)} (stated {SECONDS_PER_TRACER_STEP:.2g} s per "
            f"tracer-step)", loud, log_fn)
    base = _key(key)
    keys = _tracer_keys(base, N)
    f64 = functools.partial(jnp.asarray, dtype=jnp.float64)
    fixed = (f64(protocol.eps_z), f64(protocol.eps_x), f64(protocol.theta_z),
             f64(protocol.theta_x), f64(D), f64(Db),
             f64(_tol(protocol.theta_z, n_z, tol)), f64(_tol(protocol.theta_x, n_x, tol)))
    static = dict(order=protocol.order, n_z=n_z, n_x=n_x, solver_name=solver,
                  locate=bool(locate), record=record,
                  fickian=(form == "fickian" and rule != "everywhere"),
                  skew=(form == "fickian" and rule == "skew"))

    def call(p, k, first, np_):
        return _run(f64(p), k, *fixed, jnp.int64(first), periods=np_, **static)

    if not loud or periods == 0:
        q, (nc, nr, no, nl) = call(flat, keys, first_period, periods)
        q = np.asarray(q)
    else:
        # one period at a time, all tracers at once, so that progress can be shown: the
        # Brownian paths depend on the tracer's and the period's index only, so the blocking
        # does not change the numbers (tested); batches of tracers would (a vmapped program
        # of another width may round differently: measured, 1 ulp)
        stream = None if log_fn is None else progress.LineStream(log_fn)
        bar = progress.bar(N * periods, desc="diffusion (sde)", unit="tracer-period",
                           stream=stream)
        qc, acc, traj = jnp.asarray(flat), None, []
        try:
            for k in range(periods):
                r, st = call(qc, keys, first_period + k, 1)
                if record:
                    traj.append(np.asarray(r)[:, 0])
                    qc = jnp.asarray(traj[-1])
                else:
                    qc = r
                acc = st if acc is None else tuple(a + s for a, s in zip(acc, st,
                                                                           strict=True))
                if bar is not None:
                    bar.update(N)
        finally:
            if bar is not None:
                bar.close()
        q = np.stack(traj, axis=1) if record else np.asarray(qc)
        nc, nr, no, nl = (np.asarray(s) for s in acc)
    steps = periods * (n_z + n_x)
    if record:
        # (tracers, periods, 3) -> (periods + 1, ..., 3) with the start first
        q = np.concatenate([flat[None], np.swapaxes(q, 0, 1)], axis=0)
        q = q.reshape((periods + 1,) + lead + (3,))
    else:
        q = q.reshape(lead + (3,))
    frac = np.asarray(nl, dtype=np.float64) / max(steps, 1)
    return DiffusionResult(q, np.asarray(nc).reshape(lead), np.asarray(nr).reshape(lead),
                           np.asarray(no).reshape(lead), frac.reshape(lead), steps)


def period_map(points, protocol: Protocol, periods: int = 1, *, D, where: str = "layer",
               key=0, solver: str = "heun", dt: float = 0.01, tol: float | None = None,
               locate: bool = True, first_period: int = 0,
               form: str = "fickian",
               log_fn: Callable[[str], object] | None = None,
               D_bulk: float = 0.0) -> DiffusionResult:
    """`periods` periods of the blinking protocol with Brownian motion of coefficient `D`.

    **Arguments:**

    - `points`: array `(..., 3)` in the half ball.
    - `protocol`: the `Protocol` (angles in radians).
    - `periods`: whole number `>= 0`.
    - `D`: diffusion coefficient `>= 0` in units of `omega R^2` (`Pe = 1/D`, see `peclet`).
    - `where`: `"layer"` (Brownian motion in the flowing layer of the current rotation
      only) or `"everywhere"`.
    - `key`: a seed (int) or a jax PRNG key; tracer `i` of the flattened points uses
      `fold_in(key, i)`, rotation `m` of it `fold_in(fold_in(key, i), m)`.
    - `solver`: one of `SOLVERS` (default `"heun"`: strong order 1 for the additive noise, and
      second order for the drift, which matters at small `D`).
    - `dt`: step size (radians of rotation); each rotation takes `ceil(theta/dt)` equal steps.
    - `tol`: tolerance of the Brownian tree (default: the step); smaller values give the
      same path resolved more finely.
    - `locate`: locate the layer/bulk crossings inside a step (default `True`; `False` holds
      the region of the step's start for the whole step).
    - `form`: `"fickian"` (default: `div(D grad c)`; with `where="layer"` the interface
      reflects the noise, the deterministic part of a step decides whether it leaves the
      layer, see `docs/MODEL.md`, "Fickian diffusion") or `"ito"` (the noise of the step's
      start, crossings located on the noisy path: stationary density ~ `1/D`, the layer
      drains; kept for comparison).
    - `first_period`: the index of the first period (default 0): rotation `m` of this call
      uses the Brownian path of rotation `2 first_period + m`, so that a run streamed period
      by period (`period_map(q, protocol, 1, first_period=n)` for `n = 0, 1, ...`, the
      points in the same order) draws the same paths as one call over all periods.
    - `D_bulk`: the bulk's coefficient `>= 0` with `where="layer"` (default 0). With
      `form="fickian"` and `0 < D_bulk != D` every tracer takes the step's increment at the
      grid time as the two-region step of the splitting (`boundaries.skew_step`, the skew
      interface rule); with `form="ito"` the noise of the step's start region.

    **Returns:** a `DiffusionResult` (NumPy): the points after the last period, same shape,
    always in the half ball, and per-tracer statistics.
    """
    return _integrate(points, protocol, periods, D, where, key, solver, dt, tol, locate,
                      record=False, first_period=first_period, form=form, log_fn=log_fn,
                      D_bulk=D_bulk)


def trajectory(points, protocol: Protocol, periods: int, *, D, where: str = "layer", key=0,
               solver: str = "heun", dt: float = 0.01, tol: float | None = None,
               locate: bool = True, first_period: int = 0,
               form: str = "fickian",
               log_fn: Callable[[str], object] | None = None,
               D_bulk: float = 0.0) -> DiffusionResult:
    """`period_map` keeping the points after every period: `points` of the result has shape
    `(periods + 1, ..., 3)` (index 0: the input). Same arguments as `period_map`; the
    numbers are the same as `period_map`'s for the same key."""
    return _integrate(points, protocol, periods, D, where, key, solver, dt, tol, locate,
                      record=True, first_period=first_period, form=form, log_fn=log_fn,
                      D_bulk=D_bulk)


def diffuse(points, time: float, *, D, key=0, solver: str = "heun", dt: float = 0.01,
            tol: float | None = None, reflect_walls: bool = True) -> DiffusionResult:
    """Pure diffusion (no rotation, no flow) for the time `time`, reflected at the wall and at
    the free surface.

    **Arguments:** `points` `(..., 3)`; `time >= 0` (in `1/omega`); `D`, `key`, `solver`,
    `dt`, `tol` as in `period_map`; `reflect_walls=False` leaves the walls out (free
    Brownian motion, for convergence studies; the points may then leave the half ball).

    **Returns:** a `DiffusionResult` (`layer_fraction` and `crossings` are 0).
    """
    model.check_points(points)
    time = model.check_positive(time, "time", allow_zero=True)
    D, dt, tol = _check_options(D, "everywhere", solver, dt, tol)
    pts = np.asarray(points, dtype=np.float64)
    lead = pts.shape[:-1]
    flat = np.asarray(reflect(jnp.asarray(pts.reshape(-1, 3)))[0])
    n = _steps(time, dt)
    if n == 0:
        z = np.zeros(lead, np.int64)
        return DiffusionResult(pts.copy(), z, z, z, np.zeros(lead), 0)
    keys = _tracer_keys(_key(key), flat.shape[0])
    q, (nc, nr, no, _) = _run_pure(
        jnp.asarray(flat), keys, jnp.float64(time), jnp.float64(D),
        jnp.float64(_tol(time, n, tol)), jnp.asarray(bool(reflect_walls)), n=n,
        solver_name=solver)
    return DiffusionResult(np.asarray(q).reshape(lead + (3,)), np.asarray(nc).reshape(lead),
                           np.asarray(nr).reshape(lead), np.asarray(no).reshape(lead),
                           np.zeros(lead), n)

