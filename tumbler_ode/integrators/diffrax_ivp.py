"""Numerical integration of the piecewise velocity field with diffrax and event location.

The velocity field of one rotation (`tumbler_ode.core.model.velocity_plane`) is smooth inside
each region (flowing layer, bulk) and discontinuous across the boundary `y = -delta`; a
high-order solver integrated straight through the jump loses its order. This module
integrates **one region at a time**: the right-hand side is the model's field with the region
forced; a `diffrax.Event` stops the solve at the boundary (condition `g = y + delta` in the
bulk, `TINY - g` in the layer, both up-crossings offset by their start value); a locate
strategy (`AbstractLocate`: `Step`, `Resolve`, `Interpolate`) computes the crossing point,
with a bracketed root finder that never raises (`SafeguardedNewton`); the solve restarts in
the other region from there, with the mean step of that region's previous segment, in a
`lax.while_loop` over segments until the rotation angle `theta` is used up. Crossings are
counted over `(0, theta]`.

One whole rotation of one point is one function (`rotate_plane_unchecked`, in named steps),
batched with `jax.vmap` and compiled once per (solver, step-size mode, events on/off,
`max_steps`, root finder, locate strategy) and batch shape: batches are padded to 128
points, to the next power of two up to 4096, and run in chunks of 4096 beyond. `eps`,
`theta`, `rtol`, `atol`, `dt` and the segment cap are traced values: changing them does
not recompile (`compile_count()` counts the traces). Integration is in scaled plane
coordinates `(u, y)/L` with `w` fixed (`model.to_plane`), so the z- and x-rotations share
one compiled function and the tolerances are relative to `L` (a pole `L = 0` is a fixed
point).

Never silent. Each point gets a result code; a failed point is NaN, flagged in `success`,
and the public functions raise `RuntimeError` unless `raise_on_failure=False`. Failures
are diffrax errors, more segments than the bound `2*ceil(theta/(eps*pi)) + 4`, and the
invariants the model gives for free, checked at every segment end inside the compiled loop
(codes 101-110: passage times, domain, region, orbit label, and an a-posteriori error
estimate against the stated bound `result.error_bound`); a segment that breaks one is
solved again at a 100x tighter tolerance (twice at most) before the point fails. What the
wall corners and thick layers need (the boundary function continued past the wall, the
exit condition on the boundary itself, the entry-corner nudge, the orbit-centre fixed
point) and why each factor of the bound holds: docs/MODEL.md, "Integrators at the hard
places". Kvaerno5's cost (nfev) is not reported by diffrax (`nfev = -1`).
"""

from __future__ import annotations

import abc
import functools
from typing import ClassVar, NamedTuple, cast

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax import lax

from tumbler_ode.core import model
from tumbler_ode.core.exact import check_protocol
from tumbler_ode.core.model import from_plane, to_plane
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators._root_finder import SafeguardedNewton
from tumbler_ode.integrators.result import (  # noqa: F401  (re-exported: part of this API)
    CODE_BULK_TIME,
    CODE_ERROR_ESTIMATE,
    CODE_LABEL,
    CODE_LAYER_TIME,
    CODE_NOT_LOCATED,
    CODE_OUTSIDE,
    CODE_TOO_MANY_SEGMENTS,
    CODE_WRONG_REGION,
    EVENT_CODE,
    RESULT_MESSAGES,
    IntegrationResult,
    error_bound,
    points_only,
)

__all__ = [
    "SOLVERS",
    "ADAPTIVE_SOLVERS",
    "FIXED_STEP_SOLVERS",
    "RESULT_MESSAGES",
    "IntegrationResult",
    "rotate",
    "period_map",
    "period_map_with_stats",
    "rotate_with_stats",
    "rotate_plane_unchecked",
    "compile_count",
    "check_options",
    "AbstractLocate",
    "Step",
    "Resolve",
    "Interpolate",
    "SafeguardedNewton",
    "evaluations_per_step",
    "LOCATE_MODES",
    "MAX_STEPS",
    "MAX_SEGMENTS",
    "CODE_TOO_MANY_SEGMENTS",
    "CODE_LAYER_TIME",
    "CODE_BULK_TIME",
    "CODE_OUTSIDE",
    "CODE_WRONG_REGION",
    "CODE_NOT_LOCATED",
    "CODE_LABEL",
    "ROOT_FINDERS",
]

class _Solver(NamedTuple):
    cls: type
    #: has an embedded error estimate (usable with the PID controller, `dt=None`)
    adaptive: bool
    #: RHS evaluations per step attempt, and at the start of a segment (`None`: unknown)
    per_step: int | None
    per_start: int | None
    #: order of the step (for the first step of a segment; 1 for fixed-step solvers,
    #: where it is not used)
    order: int
    #: can take a lone step outside `diffeqsolve` (the implicit Kvaerno5 cannot: its
    #: Newton solver's state is set up there)
    explicit: bool = True


#: Solvers by name. The evaluation counts are those of diffrax 0.7.2 (FSAL solvers
#: evaluate once at a segment's start and reuse the last stage), checked against a
#: counting callback in `tests/test_diffrax_ivp.py`. The PID controller's initial
#: step-size selection adds 0 to 2 evaluations per segment (XLA merges them with the first
#: one for Tsit5/Dopri5/Dopri8); they are not included. `None` for the implicit Kvaerno5,
#: whose Newton iterations diffrax does not report.
_SOLVER_TABLE = {
    "euler": _Solver(diffrax.Euler, False, 1, 0, 1),
    "heun": _Solver(diffrax.Heun, False, 2, 0, 1),
    "midpoint": _Solver(diffrax.Midpoint, False, 2, 0, 1),
    "ralston": _Solver(diffrax.Ralston, False, 2, 0, 1),
    "bosh3": _Solver(diffrax.Bosh3, True, 3, 1, 3),
    "tsit5": _Solver(diffrax.Tsit5, True, 6, 1, 5),
    "dopri5": _Solver(diffrax.Dopri5, True, 6, 1, 5),
    "dopri8": _Solver(diffrax.Dopri8, True, 13, 1, 8),
    "kvaerno5": _Solver(diffrax.Kvaerno5, True, None, None, 5, explicit=False),
}
SOLVERS = tuple(_SOLVER_TABLE)
#: Solvers with an embedded error estimate: usable with the PID controller (`dt=None`).
ADAPTIVE_SOLVERS = tuple(k for k, v in _SOLVER_TABLE.items() if v.adaptive)
#: Solvers without an error estimate: need a fixed step `dt` (any solver accepts one).
FIXED_STEP_SOLVERS = tuple(k for k, v in _SOLVER_TABLE.items() if not v.adaptive)

#: Root-finder tolerance (in time) of the event location.
ROOT_RTOL = 1e-14
ROOT_ATOL = 1e-14

#: The step-size controller's absolute tolerance is at least ATOL_FLOOR * rtol
#: (`controller_atol`). Why a floor, and why it changes no promise: the solve runs in the
#: scaled coordinates `(u, y)/L`, of order 1 on every orbit, and the stated bound
#: `result.error_bound` depends on `max(rtol, atol)` only, so an atol below rtol buys no
#: accuracy that is promised; it only holds a component that passes through 0 (`y` on the
#: free surface, where the rtol part of the tolerance vanishes) far tighter than the
#: others. At the wall corners that component cannot be held so tight in float64: the
#: layer field `y' = u y / delta` has `delta = eps sqrt(1 - u^2)`, and a rounding of `u`
#: (1e-16) on an orbit within `a` of the wall changes `y'` by a relative `~1e-16 / a`
#: (`a ~ 1e-11` on the near-wall and free-surface orbits at rtol 1e-12): the step's error
#: estimate of `y` is then rounding noise, and a controller asked for atol 1e-16 shrinks
#: the steps until one segment spends `MAX_STEPS` (code 1; Dopri8 and Kvaerno5 at rtol
#: 1e-12 / atol 1e-16 and Kvaerno5 at rtol 1e-10 / atol 1e-14, eps >= 0.95 or at the
#: corners, in `validation/val_never_silent.py`). At rtol/100 they pass in 1-30 thousand
#: steps. The project's own choice `atol = rtol/100` is left as it is.
ATOL_FLOOR = 1e-2

#: Invariant checks at every segment end (see "Never silent" in the module docstring).
#: With `tol = max(rtol, atol)` (1e-2 for fixed-step solvers):
#: a full layer passage must last `eps*pi` within a relative `t_margin`, any other layer
#: segment at most `(1 + t_margin) eps*pi`, any bulk arc at most `(1 + t_margin) pi`, with
#: `t_margin = clip(DURATION_FACTOR * sqrt(tol), DURATION_MIN, DURATION_MAX)`; the point
#: must stay in the ball within `d_tol = min(DOMAIN_FACTOR * tol, DOMAIN_MAX) + DOMAIN_TOL`
#: and below the free surface within `y_tol = min(SURFACE_FACTOR * sqrt(tol), DOMAIN_MAX)
#: + DOMAIN_TOL`, and a segment that ends without a crossing must end in its own region
#: within `d_tol` (scaled coordinates).
#:
#: Why square roots: at the wall corners the boundary function `y + eps sqrt(L^2 - u^2)`
#: has an infinite slope in `u`, so a position error `e` of a solve becomes an error of up
#: to `~sqrt(e)` in the time and place of a crossing there (near-wall orbits, grazing
#: orbits, the wall circle), while position errors are `O(tol)` in the radius. The
#: factors are about 10x the deviations met at the hard places (`tests/test_diffrax_ivp.py`,
#: `validation/val_never_silent.py`); a missed crossing or a stall changes a duration by
#: O(1).
DURATION_FACTOR = 100.0
#: A segment that breaks an invariant is solved again at a RETRY_FACTOR tighter tolerance,
#: at most MAX_RETRIES times, before the point is reported as failed.
RETRY_FACTOR = 1e-2
MAX_RETRIES = 2
#: How far inside the layer's entry corner a layer segment starts (scaled coordinates;
#: see `_segment_start`).
ENTRY_NUDGE = 4.0 * float(np.finfo(np.float64).eps)
DURATION_MIN = 1e-7
DURATION_MAX = 0.05
DOMAIN_FACTOR = 1e3
DOMAIN_MAX = 1e-2
SURFACE_FACTOR = 10.0
#: The orbit label (r in the layer, rho in the bulk) must not change along a segment by
#: more than `LABEL_FACTOR * sqrt(tol)`: square-root conditioned near the wall, where the
#: layer label's `delta(u)` has an infinite slope. Catches a step that the embedded error
#: estimate accepted although it left the orbit (on a grazing orbit such a step can keep
#: every passage time right).
LABEL_FACTOR = 10.0

#: The a-posteriori error estimate of a rotation (checked at every segment end, inside the
#: compiled loop) must stay below ESTIMATE_FRACTION times the stated bound
#: `result.error_bound(tol, theta, eps)`, else the segment is retried and the point fails
#: with CODE_ERROR_ESTIMATE. The estimate sums, over the segments, what the model's
#: invariants say the position error is (`passage_defects`): the jump of the orbit label
#: `r` from a segment's start to the crossing that ends it (on the boundary `|u| = r`, so a
#: full passage maps `u` to `-u`: the layer's ellipse and the bulk's circle are both
#: symmetric), the drift of the region's label along a segment that ends without a
#: crossing, and each time defect (a full layer passage lasts `eps*pi`; a bulk arc lasts
#: the angle it sweeps, a solid-body rotation) times the orbit's largest speed
#: `max(rho, r/eps)`, the position error that a phase lag becomes. Why a fraction of the
#: bound, not per-segment tolerances: the per-segment checks above are coarse (they catch a
#: missed crossing); the sum is tied to what the caller is promised, however many segments
#: a long rotation has. Catches a tangential crossing near the orbit centre located at
#: the end of a step instead of at the root, where every duration and the rho label stay
#: within the per-segment tolerances (docs/MODEL.md, "What went wrong as eps -> 1"). To
#: the sum it adds the phase error of the map's shear (`shear_lag`): the signed label error
#: accumulated so far makes the orbit's period wrong by `T(r) - T(r - e)` a period, and the
#: signed sum of those lags times the flow's speed at the segment's end (`local_speed`) is
#: a position error that grows with every period (docs/MODEL.md, "The shear of the map in
#: the estimate").
ESTIMATE_FRACTION = 0.5
#: A point on an orbit of label `r <= FIXED_FRACTION * bound / 2` (`bound` =
#: `result.error_bound(tol, theta, eps)`) is returned as it is: such an orbit (the layer's
#: half-ellipse `u^2 + ((y + delta)/eps)^2 = r^2` and the bulk arc `|u| <= r` beside it)
#: lies within `2r` of the orbit centre `(0, -eps)`, a stagnation point of the layer field on
#: the boundary, so the start point is within FIXED_FRACTION of the bound of the exact
#: image. Integrating it instead is ill-posed at the tolerance: its bulk arcs cross the
#: boundary tangentially, the boundary function along them is `O((1 - eps^2) r^2)`, below
#: the solve's resolution, and a layer solve that starts on the centre stands still there.
#: (Its crossing count is reported as 0.)
FIXED_FRACTION = 0.1

#: `locate=Step()`: Newton iterations in time (each one solver step), and the bound on
#: the event condition at the located point, `STEP_LOCATE_FACTOR * sqrt(max(rtol, atol))`
#: (beyond it: CODE_NOT_LOCATED). Off the wall the iteration converges to rounding; at a
#: wall corner the flow is not Lipschitz, a single step across it is only sqrt(tol)
#: accurate, and the located point is off the boundary by O(sqrt(tol)) (`Resolve` is no
#: better there).
STEP_NEWTON = 3
#: `locate=Step()`: most Newton/bisection iterations of one crossing.
STEP_MAX_ITER = 40
STEP_LOCATE_FACTOR = 30.0

#: Default caps: solver steps per segment (static: a compile-time loop bound) and region
#: segments per rotation (traced).
MAX_STEPS = 100_000
MAX_SEGMENTS = 10_000

# Result codes, their messages and the result type live in `result.py` (shared with the
# scipy baseline): 0 success; 1..99 the diffrax RESULTS index of the failing segment;
# 100.. the invariant checks.
_EVENT_CODE = EVENT_CODE
#: The diffrax result of an event whose root find saw no sign change on the dense output
#: (`SafeguardedNewton`: an invalid bracket), although the step's end values, from which
#: diffrax decides that the event occurred, changed sign.
_BRACKET_CODE = int(diffrax.RESULTS.promote(optx.RESULTS.nonlinear_divergence)._value)
#: Such an event is the crossing where its point lies on the boundary to rounding:
#: `|1 - u^2 - (y/eps)^2| <= ROUNDING_FACTOR * float64 eps` with `y <= 0` (scaled
#: coordinates). At a wall corner the event condition `y + eps sqrt(1 - u^2)` turns a
#: rounding difference of `u` between the step's end and its dense output (one ulp) into
#: `~eps sqrt(2 ulp) ~ 1e-8`, of either sign, and a solver that creeps up to the corner in
#: steps of ~1e-9 (the implicit Kvaerno5, whose Newton iteration needs the field's
#: Jacobian, unbounded there) sees the whole last step within two ulp of the corner: no
#: sign change on the dense output. The polynomial form has the boundary `y = -delta` as
#: its zero set for `y <= 0` and no square root: the test measures the distance to the
#: boundary (in `u` at a corner, ~`ROUNDING_FACTOR` ulp), not the condition's.
ROUNDING_FACTOR = 16.0
_ROUNDING_TOL = ROUNDING_FACTOR * float(np.finfo(np.float64).eps)


# --------------------------------------------------------------------------------------
# Core: one rotation of one point in plane coordinates
# --------------------------------------------------------------------------------------

_TRACES: dict[tuple, int] = {}


def compile_count(key: tuple | None = None) -> int:
    """Number of times the batched core was traced (compiled), for one static
    configuration `(solver, adaptive, events, max_steps, root_finder, locate)` or in
    total."""
    if key is None:
        return sum(_TRACES.values())
    return _TRACES.get(key, 0)


def evaluations_per_step(solver: str) -> tuple[int, int] | None:
    """`(RHS evaluations per step attempt, RHS evaluations at a segment's start)` of a
    solver in diffrax 0.7.2 (`None` for the implicit Kvaerno5)."""
    _check_solver(solver)
    _, _, per_step, per_start, _, _ = _SOLVER_TABLE[solver]
    return None if per_step is None else (per_step, cast(int, per_start))  # both or neither


def controller_atol(rtol, atol, xp=np):
    """The absolute tolerance the step-size controller is given: `atol`, at least
    `ATOL_FLOOR * rtol` (see ATOL_FLOOR); `xp` is `numpy` or `jax.numpy`."""
    return xp.maximum(atol, ATOL_FLOOR * rtol)


def invariant_tolerances(tol, xp=np):
    """`(t_margin, d_tol, y_tol, label_tol)` of the invariant checks at every segment end
    for `tol = max(rtol, atol)` (see the constants above); `xp` is `numpy` or `jax.numpy`,
    so the scipy reference applies the same formulas."""
    root = xp.sqrt(tol)
    t_margin = xp.clip(DURATION_FACTOR * root, DURATION_MIN, DURATION_MAX)
    d_tol = xp.minimum(DOMAIN_FACTOR * tol, DOMAIN_MAX) + model.DOMAIN_TOL
    y_tol = xp.minimum(SURFACE_FACTOR * root, DOMAIN_MAX) + model.DOMAIN_TOL
    label_tol = LABEL_FACTOR * root + model.DOMAIN_TOL
    return t_margin, d_tol, y_tol, label_tol


def orbit_label(u, y, eps, layer):
    """The orbit label conserved along a region's field, in scaled plane coordinates
    (`L = 1`): `r` in the layer (`r^2 = u^2 + ((y + delta)/eps)^2`, `delta` continued past
    the wall), `rho` in the bulk (`rho^2 = u^2 + y^2`). NumPy in, NumPy out."""
    xp, _ = model.array_namespace(u, y, eps)
    c = model.boundary_plane(u, y, 0.0, eps) / eps
    return xp.where(layer, xp.sqrt(u * u + c * c), xp.sqrt(u * u + y * y))


def orbit_r(u, y, eps, layer, xp=np):
    """The layer label `r` of the orbit through a point (scaled plane coordinates): the
    layer label in the layer, and from the bulk circle's `rho` in the bulk
    (`rho^2 = r^2 (1 - eps^2) + eps^2`; square-root conditioned near the orbit centre)."""
    rho2 = u * u + y * y
    r_bulk = xp.sqrt(xp.maximum(rho2 - eps * eps, 0.0) / (1.0 - eps * eps))
    return xp.where(layer, orbit_label(u, y, eps, True), r_bulk)


def _start_label(s0, eps, layer, entered, xp):
    # the orbit label r of a segment's start: |u| at a crossing (the boundary point
    # (+-r, -delta(r))), else from the region's own label
    u0, y0 = s0[0], s0[1]
    return xp.minimum(xp.where(entered, xp.abs(u0), orbit_r(u0, y0, eps, layer, xp)), 1.0)


def passage_defects(s0, s1, dur, eps, layer, entered, hit, xp=np):
    """`(label_jump, time_defect)` of one region segment in scaled plane coordinates, from
    its start `s0` to its end `s1` after `dur`, for the a-posteriori error estimate (see
    ESTIMATE_FRACTION): `label_jump` is the change of the orbit label `r` (a position
    error), `time_defect` the passage-time error times the orbit's largest speed
    `max(rho, r/eps)` (the position error a phase lag becomes). `xp`: `numpy` or
    `jax.numpy` (the scipy reference applies the same formula)."""
    u0, y0, u1, y1 = s0[0], s0[1], s1[0], s1[1]
    rho0 = xp.sqrt(u0 * u0 + y0 * y0)
    r0 = _start_label(s0, eps, layer, entered, xp)
    drift = xp.abs(orbit_label(u1, y1, eps, layer) - orbit_label(u0, y0, eps, layer))
    jump = xp.where(hit, xp.abs(xp.abs(u1) - r0), drift)
    # a bulk arc is a clockwise rotation by its duration: the angle it sweeps
    swept = xp.arctan2(-(u0 * y1 - y0 * u1), u0 * u1 + y0 * y1)
    swept = xp.where(swept < -0.5 * np.pi, swept + 2.0 * np.pi, swept)
    t_def = xp.where(layer, xp.where(entered & hit, xp.abs(dur - eps * np.pi), 0.0),
                     xp.abs(dur - swept))
    rho_r = xp.sqrt(r0 * r0 * (1.0 - eps * eps) + eps * eps)
    speed = xp.maximum(xp.where(layer, rho_r, rho0), r0 / eps)
    return jump, t_def * speed


def orbit_period(r, eps, xp=np):
    """The period of the orbit of layer label `r` (scaled, `L = 1`): `eps pi` in the layer
    plus the bulk arc's `pi - 2 beta`, `beta = atan(delta(r)/r)`,
    `delta(r) = eps sqrt(1 - r^2)`."""
    d = eps * xp.sqrt(xp.maximum(1.0 - r * r, 0.0))
    return eps * np.pi + np.pi - 2.0 * xp.arctan2(d, r)


def shear_lag(s0, s1, dur, eps, layer, entered, hit, label_err, xp=np):
    """`(lag, label_err)` of one segment for the a-posteriori error estimate (see
    ESTIMATE_FRACTION): the phase lag (in time, signed) that the accumulated signed label
    error adds over the segment's duration `dur`, and the signed label error after it (the
    segment's own change of `r` added to the error `label_err` before it). `local_speed`
    turns the lag into a position error.

    The map shears: orbits of neighbouring labels have different periods `T(r)`
    (`orbit_period`), so a label error made at one crossing becomes a phase error that
    grows with every period after it (near the wall `dT/dr ~ eps/sqrt(1 - r)` is
    unbounded). A segment on the orbit `r` whose true label is `r - label_err` gains
    `T(r) - T(r - label_err)` of time a period, so `dur / T(r)` of that over the segment
    (the period difference itself, not `dT/dr`: near `r = 1` it is the square root of the
    label error). Signed, so that label errors that alternate in sign, and their lags,
    cancel as they do in the solution; a drift of one sign adds up."""
    u1, y1 = s1[0], s1[1]
    r0 = _start_label(s0, eps, layer, entered, xp)
    r1 = xp.minimum(orbit_r(u1, y1, eps, layer, xp), 1.0)
    change = xp.where(hit, xp.minimum(xp.abs(u1), 1.0), r1) - r0
    t0 = orbit_period(r0, eps, xp)
    true_r = xp.clip(r0 - label_err, 0.0, 1.0)
    lag = (t0 - orbit_period(true_r, eps, xp)) * dur / t0
    return lag, label_err + change


def local_speed(s1, eps, layer, hit, xp=np):
    """The speed of the flow at a segment's end `s1` (scaled): a time lag `tau` of the
    solution there is a position error `~ tau` times it. At a crossing (on the boundary)
    the larger of the two regions' speeds."""
    vl = model.velocity_plane(s1[0], s1[1], 0.0, eps, True, continued=True)
    vb = model.velocity_plane(s1[0], s1[1], 0.0, eps, False, continued=True)
    sl = xp.sqrt(vl[0] * vl[0] + vl[1] * vl[1])
    sb = xp.sqrt(vb[0] * vb[0] + vb[1] * vb[1])
    return xp.where(hit, xp.maximum(sl, sb), xp.where(layer, sl, sb))


def _forced_field(t, s, args):
    # scaled plane coordinates (U, Y) = (u, y)/L: the cross-section flow is the same for
    # every L, so the field is the model's at L = 1 (w = 0), continued past the wall
    eps, layer = args[:2]
    du, dy, _ = model.velocity_plane(s[0], s[1], 0.0, eps, layer, continued=True)
    return jnp.stack([du, dy])


def _plain_field(t, s, args):
    eps = args[0]
    du, dy, _ = model.velocity_plane(s[0], s[1], 0.0, eps)
    return jnp.stack([du, dy])


#: The smallest normal float64: the layer's exit condition is `TINY - g`, so that it turns
#: positive where `g <= 0`, on the boundary included (points on `y = -delta`, and the wall
#: corners where `delta = 0`, belong to the bulk). With `-g` a layer solve that reached a
#: corner exactly (`g = 0`) never fired its exit and stood still there.
_TINY = float(np.finfo(np.float64).tiny)


def _raw_condition(s, eps, layer):
    # g = y + delta (signed past the wall) rises through 0 from bulk into layer, falls to
    # 0 from layer into bulk; each condition is written so that its crossing is an
    # up-crossing (direction=True), so a restart on the boundary cannot fire at once.
    g = model.boundary_plane(s[0], s[1], 0.0, eps)
    return jnp.where(layer, _TINY - g, g)


def _event_condition(t, y, args, **kwargs):
    # minus the start value where that is positive: a located crossing may end a rounding
    # error on the near side of the boundary (g = +1e-15 after a layer exit); the next
    # segment's condition then starts above 0 and, with direction=True, could not fire
    # until it had dipped below 0 first, which a point heading back across (at the wall
    # corners) never does. Shifted, every segment starts at a condition <= 0.
    eps, layer, c0 = args
    return _raw_condition(y, eps, layer) - c0


def _bool_condition(t, y, args, **kwargs):
    # for `locate="step"`: stop at the end of the step in which the region was left
    return _event_condition(t, y, args) > 0


# --------------------------------------------------------------------------------------
# Strategies: how a crossing is located (`locate=`), and the event's root finder
# --------------------------------------------------------------------------------------


class _Segment(NamedTuple):
    """One region segment as it ends: the end point `s1` at time `t1` (the crossing where
    `hit`; `t_solve`: where the solve stopped), the diffrax/locate result `code` (`ok`
    where that is a success or the event), and the cost counters so far."""

    s1: jax.Array
    t1: jax.Array
    t_solve: jax.Array
    code: jax.Array
    ok: jax.Array
    hit: jax.Array
    accepted: jax.Array
    rejected: jax.Array
    extra_starts: jax.Array
    extra_evals: jax.Array


class AbstractLocate(eqx.Module):
    """How the crossing point of a segment that ends in an event is computed (the `locate`
    option of `rotate_with_stats`). A strategy gives the segment's `diffrax.Event` and
    refines the segment's end once the solve has stopped."""

    #: Takes single solver steps outside `diffeqsolve` (explicit solvers only).
    lone_steps: ClassVar[bool] = False

    @abc.abstractmethod
    def event(self, root_finder) -> diffrax.Event:
        """The event that stops a segment's solve at the boundary."""

    @abc.abstractmethod
    def refine(self, rot: _Rotation, c: dict, seg: _Segment, dt0, fac) -> _Segment:
        """The segment with its crossing point located (`c`: the loop state at the
        segment's start; `dt0`, `fac`: the segment's first step and tolerance factor)."""


class Interpolate(AbstractLocate):
    """The crossing point is diffrax's dense output at the root of the event condition
    (cheap; the dense output's order)."""

    def event(self, root_finder):
        return diffrax.Event(_event_condition, root_finder=root_finder, direction=True)

    def refine(self, rot, c, seg, dt0, fac):
        return seg


class Step(AbstractLocate):
    """The solve stops at the end of the step past the crossing, where its point has the
    solver's step accuracy; the crossing is found by Newton iterations in time, each
    iterate one solver step back from that point (a second-order Taylor first guess, then
    at least `STEP_NEWTON` iterations, bracketed by the step), then moved onto the
    boundary along the flow."""

    lone_steps: ClassVar[bool] = True

    def event(self, root_finder):
        return diffrax.Event(_bool_condition)

    def refine(self, rot, c, seg, dt0, fac):
        del dt0, fac
        back = _StepBack(rot, c, seg)
        n_it, dt_back = back.newton(back.first_guess())
        # then onto the boundary along the flow (an error O(dt^2) in the last, tiny
        # Newton correction dt)
        t_fix, y_cross = rot.onto_boundary(back.t_end + dt_back, back.one_step(dt_back),
                                           c["layer"])
        G_end, _ = back.newton_correction(y_cross)
        # A crossing lies in the cross-section (g = 0 with y <= 0 needs |u| <= L): a
        # located point past the wall by the corner's sqrt(tol) conditioning is put
        # back on the wall (the exit corner itself on y = 0).
        y_cross = y_cross.at[0].set(jnp.clip(y_cross[0], -1.0, 1.0))
        hit = seg.hit
        lost = hit & ~(jnp.abs(G_end) <= STEP_LOCATE_FACTOR * jnp.sqrt(rot.tol))
        return seg._replace(
            s1=jnp.where(hit, y_cross, seg.s1),
            t1=jnp.where(hit, jnp.clip(t_fix, c["t"], back.t_end), seg.t1),
            extra_evals=seg.extra_evals + hit.astype(jnp.int64) * (
                (n_it + 1) * rot.info.per_step + n_it + 6),
            code=jnp.where(lost, CODE_NOT_LOCATED, seg.code),
            ok=seg.ok & ~lost,
        )


class Resolve(AbstractLocate):
    """The segment is integrated again up to the dense-output event time (no dense
    output), then stepped onto the boundary along the flow: the crossing point gets the
    solver's step accuracy, for twice the steps of the segments that end in a crossing."""

    def event(self, root_finder):
        return diffrax.Event(_event_condition, root_finder=root_finder, direction=True)

    def refine(self, rot, c, seg, dt0, fac):
        hit = seg.hit
        t_stop = jnp.where(hit, seg.t1, c["t"])
        sol2 = rot.solve(c["t"], c["s"], c["layer"], t_stop, False, dt0, fac)
        code2 = sol2.result._value.astype(jnp.int64)
        acc2, rej2 = _steps(sol2)
        t_fix, s_fix = rot.onto_boundary(t_stop, sol2.ys[-1], c["layer"])
        return seg._replace(
            s1=jnp.where(hit, s_fix, seg.s1),
            t1=jnp.where(hit, jnp.clip(t_fix, c["t"], rot.theta), seg.t1),
            accepted=seg.accepted + acc2, rejected=seg.rejected + rej2,
            extra_starts=seg.extra_starts + hit.astype(jnp.int64),
            extra_evals=seg.extra_evals + 2 * hit.astype(jnp.int64),
            ok=seg.ok & (code2 == 0),
            code=jnp.where(code2 != 0, code2, seg.code),
        )


#: The user-facing names of the strategies (the `locate=` and `root_finder=` strings);
#: the one place where a name becomes an object.
LOCATE_MODES: dict[str, AbstractLocate] = {
    "step": Step(), "resolve": Resolve(), "interpolate": Interpolate()}
ROOT_FINDERS: dict[str, SafeguardedNewton] = {
    "newton": SafeguardedNewton(rtol=ROOT_RTOL, atol=ROOT_ATOL),  # type: ignore[call-arg]
    "bisection": SafeguardedNewton(  # type: ignore[call-arg]  # norm: a ClassVar (equinox)
        rtol=ROOT_RTOL, atol=ROOT_ATOL, newton=False),
}


def _strategy(value, table: dict, base: type, what: str):
    if isinstance(value, base):
        return value
    if isinstance(value, str) and value in table:
        return table[value]
    raise ValueError(f"unknown {what} {value!r}: expected one of {tuple(table)} or an "
                     f"instance of {base.__name__}")


# --------------------------------------------------------------------------------------
# Core: one rotation of one point in plane coordinates, in named steps
# --------------------------------------------------------------------------------------


def _steps(sol):
    return (sol.stats["num_accepted_steps"].astype(jnp.int64),
            sol.stats["num_rejected_steps"].astype(jnp.int64))


class _Rotation:
    """What every segment of one rotation shares (built at trace time): the solver, the
    field, the event, the tolerances of the invariant checks and the scale `L`."""

    def __init__(self, w, eps, theta, rtol, atol, dt, max_segments, *, solver, adaptive,
                 events, max_steps, root_finder, locate):
        f64 = jnp.float64
        self.info = _SOLVER_TABLE[solver]
        self.solv = self.info.cls()
        self.adaptive, self.events, self.max_steps, self.locate = (
            adaptive, events, max_steps, locate)
        self.theta = jnp.asarray(theta, f64)
        self.eps = eps = jnp.asarray(eps, f64)
        self.rtol = rtol = jnp.asarray(rtol, f64)
        self.atol = atol = jnp.asarray(atol, f64)
        self.term = diffrax.ODETerm(_forced_field if events else _plain_field)
        self.event = locate.event(root_finder) if events else None
        self.t_layer = eps * jnp.pi
        # invariant checks (module docstring, "Never silent"): stated tolerances
        self.tol = jnp.maximum(rtol, atol) if adaptive else jnp.asarray(1e-2, f64)
        self.t_margin, self.d_tol, self.y_tol, self.label_tol = invariant_tolerances(
            self.tol, jnp)
        self.L = jnp.sqrt(model.half_length_sq(w))
        # First step of a region's first segment: a fraction of the region's time scale
        # (eps in the layer, 1 in the bulk) scaled by tol^(1/(order+1)); later segments
        # start with the mean step of that region's previous segment (orbits repeat, so
        # the last passage through a region is the best guess for the next).
        self.order = order = self.info.order
        if adaptive:
            h0 = 0.3 * (rtol ** (1.0 / (order + 1)))
            self.dt_first = jnp.stack([h0, h0 * eps])  # [bulk, layer]
        else:
            self.dt_first = jnp.stack([dt, dt])
        self.estimate_cap = ESTIMATE_FRACTION * error_bound(self.tol, self.theta, eps, jnp)
        # Every orbit spends eps*pi in the layer, so its period is >= eps*pi and a
        # rotation by theta crosses the boundary at most 2*ceil(theta/(eps*pi)) + 2 times:
        # more segments mean chattering at a degenerate place, and the point fails at once
        # instead of holding its whole batch (vmap runs in lockstep) up to `max_segments`.
        self.seg_cap = jnp.minimum(
            max_segments, 2 * jnp.ceil(self.theta / (eps * jnp.pi)).astype(jnp.int64) + 4
        )

    def controller(self, fac):
        if self.adaptive:
            return diffrax.PIDController(rtol=self.rtol * fac,
                                         atol=controller_atol(self.rtol, self.atol, jnp) * fac)
        return diffrax.ConstantStepSize()

    def gap(self, s):
        return model.boundary_plane(s[0], s[1], 0.0, self.eps)

    def segment_args(self, s, layer):
        # the field's and the event's arguments of a segment that starts at s
        return (self.eps, layer, jnp.maximum(_raw_condition(s, self.eps, layer), 0.0))

    def solve(self, t, s, layer, t_end, with_event, dt0, fac):
        # The field is autonomous: each segment is solved in time relative to its start,
        # [0, t_end - t], so event times stay O(orbit period) however large theta is (in
        # absolute time the event root-find could not meet its 1e-14 tolerance once
        # t ~ 100 orbits). `ts` is shifted back to absolute time.
        f64 = jnp.float64
        sol = diffrax.diffeqsolve(
            self.term, self.solv, t0=jnp.zeros((), f64), t1=t_end - t, dt0=dt0, y0=s,
            args=self.segment_args(s, layer), stepsize_controller=self.controller(fac),
            event=self.event if with_event else None, max_steps=self.max_steps,
            throw=False, adjoint=diffrax.ForwardMode(), saveat=diffrax.SaveAt(t1=True),
        )
        return eqx.tree_at(lambda r: r.ts, sol, sol.ts + t)

    def onto_boundary(self, t, s, layer):
        # One Newton step in time along the flow of the current region, twice:
        # dt = -g / (grad g . f), s += f dt. Moves the point onto y = -delta with an error
        # O(dt^2) (dt is the event-time error, ~ the dense-output error).
        for _ in range(2):
            f = _forced_field(t, s, (self.eps, layer))
            g, gdot = jax.jvp(self.gap, (s,), (f,))
            ok = jnp.isfinite(gdot) & (gdot != 0)
            dt_fix = jnp.where(ok, -g / jnp.where(ok, gdot, 1.0), 0.0)
            t, s = t + dt_fix, s + f * dt_fix
        return t, s


class _StepBack:
    """`Step`'s Newton iteration in time on the event condition `G`, each iterate one
    solver step back from the end `y_end` of the step past the crossing (by less than the
    step just accepted, so within its accuracy): `dt <- dt - G/(grad G . f)`."""

    def __init__(self, rot: _Rotation, c: dict, seg: _Segment):
        self.rot, self.t_start = rot, c["t"]
        self.t_end, self.y_end = seg.t_solve, seg.s1
        self.args = rot.segment_args(c["s"], c["layer"])
        self.state0 = rot.solv.init(rot.term, 0.0, -1e-3, self.y_end, self.args)

    def one_step(self, dt_back):
        y1, _, _, _, _ = self.rot.solv.step(self.rot.term, 0.0, dt_back, self.y_end,
                                            self.args, self.state0, made_jump=True)
        return y1

    def newton_correction(self, y):
        f = _forced_field(0.0, y, self.args)
        G, Gdot = jax.jvp(lambda z: _event_condition(0.0, z, self.args), (y,), (f,))
        okd = jnp.isfinite(Gdot) & (Gdot != 0)
        return G, jnp.where(okd, -G / jnp.where(okd, Gdot, 1.0), 0.0)

    def first_guess(self):
        # the root of the condition's second-order Taylor polynomial in time at the step
        # end (error O(h^3) instead of the linear guess's O(h^2))
        def gdot(z):
            return jax.jvp(lambda q: _event_condition(0.0, q, self.args), (z,),
                           (_forced_field(0.0, z, self.args),))

        f_end = _forced_field(0.0, self.y_end, self.args)
        (G0, a), (_, b) = jax.jvp(gdot, (self.y_end,), (f_end,))
        disc = a * a - 2.0 * b * G0
        den = a + jnp.sign(a) * jnp.sqrt(jnp.maximum(disc, 0.0))
        quad = -2.0 * G0 / jnp.where(den != 0, den, 1.0)
        lin = -G0 / jnp.where(a != 0, a, 1.0)
        dt_back = jnp.where((disc >= 0) & (den != 0) & jnp.isfinite(quad), quad, lin)
        dt_back = jnp.where(jnp.isfinite(dt_back), dt_back, 0.0)
        return jnp.clip(dt_back, self.t_start - self.t_end, 0.0)

    def newton(self, dt_back):
        """Newton safeguarded by bisection on the bracket [segment start, step end] (the
        condition is <= 0 at the start, > 0 at the end): near the wall corners the
        condition has unbounded curvature in time and plain Newton can cycle. At least
        STEP_NEWTON iterations, then on until the correction is below ROOT_ATOL or
        STEP_MAX_ITER iterations. **Returns:** `(iterations, dt_back)`."""
        lo_t = self.t_start - self.t_end

        def body(k):
            it, dtb, lo, hi, _ = k
            G, ddt = self.newton_correction(self.one_step(dtb))
            lo = jnp.where(G <= 0, dtb, lo)
            hi = jnp.where(G > 0, dtb, hi)
            nxt = dtb + ddt
            # (a Newton iterate on the bracket's edge is the converged one; a zero
            # correction off the root means no usable slope: bisect)
            inside = jnp.isfinite(nxt) & (nxt >= lo) & (nxt <= hi)
            usable = (inside & (ddt != 0)) | (G == 0)
            nxt = jnp.where(usable, nxt, 0.5 * (lo + hi))
            return it + 1, jnp.clip(nxt, lo_t, 0.0), lo, hi, jnp.abs(nxt - dtb)

        def cond(k):
            it, _, _, _, step = k
            return (it < STEP_NEWTON) | ((it < STEP_MAX_ITER) & (step > ROOT_ATOL))

        f64 = jnp.float64
        n_it, dt_back, _, _, _ = lax.while_loop(
            cond, body,
            (jnp.zeros((), jnp.int64), dt_back, lo_t, jnp.zeros((), f64), jnp.ones((), f64)))
        return n_it, dt_back


def _initial_state(rot: _Rotation, u, y) -> dict:
    """The loop state at `t = 0`: the scaled start point and its region (a point on the
    boundary that the bulk flow carries into the layer starts in the layer), or `t = theta`
    at once for an orbit within FIXED_FRACTION of the bound of the orbit centre."""
    f64 = jnp.float64
    eps, L = rot.eps, rot.L
    L_safe = jnp.where(L > 0, L, 1.0)
    zero_i = jnp.zeros((), jnp.int64)
    # (a pole, L = 0, is a fixed point: a harmless bulk point rides along, and the result
    # is L * (U, Y) = 0)
    s0 = jnp.where(L > 0, jnp.stack([u / L_safe, y / L_safe]),
                   jnp.stack([jnp.zeros((), f64), -0.5 * (1.0 + eps)]))
    s0 = s0.astype(f64)
    # The region is decided in the coordinates that are integrated (the scaled ones), so
    # that the boundary rule holds there: a point that rounding puts a hair inside the
    # layer in physical coordinates but on the boundary in scaled ones (the wall corners)
    # starts in the bulk, and vice versa. Either way the two differ by a rounding error
    # of the start point.
    g0 = rot.gap(s0)
    layer0 = g0 > 0
    if rot.events:
        # A point exactly on the boundary belongs to the bulk; where the bulk flow carries
        # it into the layer (the layer entry, u < 0) it starts in the layer (a crossing at
        # t = 0, not counted: crossings are counted over (0, theta]).
        def gdot_of(s):
            return jax.jvp(rot.gap, (s,), (_forced_field(0.0, s, (eps, False)),))[1]

        gdot_bulk, gddot_bulk = jax.jvp(gdot_of, (s0,), (_forced_field(0.0, s0, (eps, False)),))
        on_boundary = g0 == 0
        # (at the orbit centre (0, -eps) the bulk flow is tangent to the boundary, gdot = 0,
        # and the bulk circle rho = eps curves into the layer: the second derivative decides)
        into_layer = (gdot_bulk > 0) | ((gdot_bulk == 0) & (gddot_bulk > 0))
        enters = ~layer0 & on_boundary & into_layer & (rot.theta > 0)
        layer0 = layer0 | enters
    else:
        enters = jnp.zeros((), bool)
    # Orbits of label r below FIXED_FRACTION * bound / 2 lie within 2r of the orbit centre
    # (0, -eps), a stagnation point of the layer field: the start point is returned, within
    # FIXED_FRACTION of the bound (see FIXED_FRACTION). Adaptive solves only: a fixed step
    # promises no tolerance, so no bound makes the shortcut correct there.
    r_start = orbit_r(s0[0], s0[1], eps, layer0, jnp)
    fixed = rot.events & rot.adaptive & (
        r_start <= 0.5 * FIXED_FRACTION * error_bound(rot.tol, rot.theta, eps, jnp))
    return dict(
        t=jnp.where(fixed, rot.theta, jnp.zeros((), f64)), s=s0, layer=layer0,
        entered=enters, result=zero_i,
        accepted=zero_i, rejected=zero_i, crossings=zero_i, segments=zero_i,
        extra_starts=zero_i, extra_evals=zero_i, residual=jnp.zeros((), f64),
        dt_region=rot.dt_first, passage=jnp.zeros((), f64), retry=zero_i, retries=zero_i,
        estimate=jnp.zeros((), f64), defects=jnp.zeros((), f64),
        label_err=jnp.zeros((), f64), lag=jnp.zeros((), f64),
    )


def _segment_start(rot: _Rotation, c: dict) -> dict:
    """The state with a layer segment's start moved off the wall corner's degenerate
    places (events only):

    The layer's entry corner (-L, 0) (where the wall circle enters the layer) is a zero of
    the layer field, which is not Lipschitz there: u' = sqrt(L^2-u^2)/eps on y = 0 has the
    solution that stays as well as the one that moves on. The model's orbit moves on along
    y = 0 (the streamline r = L). A layer segment that starts within ENTRY_NUDGE of the
    corner starts ENTRY_NUDGE inside it, on the same streamline (every point of y = 0 has
    r = L): a phase shift of eps*sqrt(2*ENTRY_NUDGE) ~ 4e-8 eps, far below the wall
    circle's own sqrt(rtol) conditioning.

    An entry located at the corner can also lie a hair above the free surface: there the
    boundary function is square-root conditioned, so a position error e of the bulk solve
    moves the located crossing by up to eps*sqrt(2e) along the wall, to y > 0. A layer
    segment starts on or below the free surface (y -> min(y, 0): the projection onto the
    domain, which moves the point towards the exact entry (-r, -delta(r)) of its near-wall
    orbit); above it the layer field has y' = u y / delta > 0 / ~0 and would throw it
    down.

    And an entry located near the corner can lie in the bulk, below the boundary by more
    than the region check's `d_tol`: a bulk circle that the solve ends a hair outside the
    wall circle meets the continued boundary function's square root there, and the
    located point's condition is only held under `STEP_LOCATE_FACTOR sqrt(tol)`. The
    layer field there is not the layer's flow: `y' = u y / delta` with `|y| >> delta`
    near the corner (`delta -> 0`) throws the point up, above the free surface. Such a
    layer segment starts instead where its bulk circle enters the layer (`bulk_entry`:
    the same label `rho`, moved along the orbit by the located crossing's own error; at
    `rho >= 1` the corner)."""
    if not rot.events:
        return c
    s = c["s"]
    below = c["layer"] & c["entered"] & (rot.gap(s) < -rot.d_tol)
    s = jnp.where(below, bulk_entry(s, rot.eps, jnp), s)
    su = jnp.where(c["layer"], jnp.maximum(s[0], -1.0 + ENTRY_NUDGE), s[0])
    sy = jnp.where(c["layer"], jnp.minimum(s[1], 0.0), s[1])
    return dict(c, s=jnp.stack([su, sy]))


def bulk_entry(s, eps, xp=np):
    """The point where the bulk circle through the scaled point `s` (label `rho`) enters
    the layer: on the entry side `u < 0` at `y = -eps sqrt((1 - rho^2)/(1 - eps^2))`
    (where the circle `u^2 + y^2 = rho^2` meets the boundary `u^2 + (y/eps)^2 = 1`); the
    wall corner `(-1, 0)` for `rho >= 1`. `xp`: `numpy` or `jax.numpy`."""
    rho2 = s[0] * s[0] + s[1] * s[1]
    yc = -eps * xp.sqrt(xp.maximum(1.0 - rho2, 0.0) / (1.0 - eps * eps))
    uc = -xp.minimum(xp.sqrt(xp.maximum(rho2 - yc * yc, 0.0)), 1.0)
    return xp.stack([uc, yc])


def _on_boundary(s, eps):
    """Whether the scaled point `s` lies on the boundary `y = -delta` to rounding (see
    ROUNDING_FACTOR)."""
    u, y = s[0], s[1]
    q = y / eps
    return (jnp.abs(1.0 - u * u - q * q) <= _ROUNDING_TOL) & (y <= 0.0)


def _solve_segment(rot: _Rotation, c: dict) -> tuple[_Segment, jax.Array, jax.Array]:
    """Solve the segment that starts at the state `c` until its event or `theta`, its
    crossing located by the `locate` strategy (an event whose root find saw no sign change
    is the crossing where its point lies on the boundary to rounding, see
    ROUNDING_FACTOR). A retried segment (see `_advance`) runs at a RETRY_FACTOR tighter
    tolerance per retry, from a tenth of the step. **Returns:** `(segment, dt0, fac)`."""
    f64 = jnp.float64
    region = c["layer"].astype(jnp.int64)
    dt0 = c["dt_region"][region] if rot.events else rot.dt_first[0]
    fac = RETRY_FACTOR ** c["retry"].astype(f64)
    if rot.adaptive:
        dt0 = jnp.where(c["retry"] > 0, 0.1 * dt0 * fac ** (1.0 / (rot.order + 1)), dt0)
    sol = rot.solve(c["t"], c["s"], c["layer"], rot.theta, rot.events, dt0, fac)
    code = sol.result._value.astype(jnp.int64)
    if rot.events:
        code = jnp.where((code == _BRACKET_CODE) & _on_boundary(sol.ys[-1], rot.eps),
                         _EVENT_CODE, code)
    hit = code == _EVENT_CODE
    acc, rej = _steps(sol)
    seg = _Segment(s1=sol.ys[-1], t1=jnp.where(hit, sol.ts[-1], rot.theta),
                   t_solve=sol.ts[-1], code=code, ok=(code == 0) | hit, hit=hit,
                   accepted=acc, rejected=rej, extra_starts=c["extra_starts"],
                   extra_evals=c["extra_evals"])
    if rot.events:
        seg = rot.locate.refine(rot, c, seg, dt0, fac)
    return seg, dt0, fac


def _check_segment(rot: _Rotation, c: dict, seg: _Segment):
    """The segment's result code after the invariants the model gives for free (module
    docstring, "Never silent"), and the rotation's error estimate with this segment.
    **Returns:** `(result, (estimate, defects, label_err, lag), segments, dur,
    full_passage, g)`."""
    eps, events = rot.eps, rot.events
    s1, t1, hit = seg.s1, seg.t1, seg.hit
    g = rot.gap(s1)
    segments = c["segments"] + 1
    result = jnp.where(seg.ok, 0, seg.code)
    result = jnp.where(
        seg.ok & hit & (segments >= rot.seg_cap) & (t1 < rot.theta), CODE_TOO_MANY_SEGMENTS,
        result
    )
    dur = t1 - c["t"]
    layer = c["layer"]
    t_layer, t_margin, d_tol = rot.t_layer, rot.t_margin, rot.d_tol
    full_passage = layer & c["entered"] & hit
    layer_bad = jnp.where(
        full_passage,
        jnp.abs(dur - t_layer) > t_margin * t_layer,
        dur > (1.0 + t_margin) * t_layer,
    )
    bulk_bad = dur > (1.0 + t_margin) * jnp.pi
    time_bad = events & jnp.where(layer, layer_bad, bulk_bad)
    outside = (s1[0] * s1[0] + s1[1] * s1[1] > (1.0 + d_tol) ** 2) | (s1[1] > rot.y_tol)
    outside = outside | ~jnp.all(jnp.isfinite(s1))
    wrong_region = events & ~hit & jnp.where(layer, g < -d_tol, g > d_tol)
    # the orbit label is conserved along each region's field: r in the layer
    # (r^2 = u^2 + ((y + delta)/eps)^2), rho in the bulk (rho^2 = u^2 + y^2)
    label_drift = jnp.abs(orbit_label(s1[0], s1[1], eps, layer)
                          - orbit_label(c["s"][0], c["s"][1], eps, layer))
    label_bad = events & ~(label_drift <= rot.label_tol)
    jump, t_def = passage_defects(c["s"], s1, dur, eps, layer, c["entered"], hit, jnp)
    d_lag, label_err = shear_lag(c["s"], s1, dur, eps, layer, c["entered"], hit,
                                 c["label_err"], jnp)
    speed = local_speed(s1, eps, layer, hit, jnp)
    lag = c["lag"] + d_lag
    defects = c["defects"] + jump + t_def
    estimate = defects + jnp.abs(lag) * speed
    estimate_bad = events & ~(estimate <= rot.estimate_cap)
    for bad, code_bad in ((wrong_region, CODE_WRONG_REGION), (outside, CODE_OUTSIDE),
                          (label_bad, CODE_LABEL),
                          (time_bad & layer, CODE_LAYER_TIME),
                          (time_bad & ~layer, CODE_BULK_TIME),
                          (estimate_bad, CODE_ERROR_ESTIMATE)):
        result = jnp.where((result == 0) & bad, code_bad, result)
    return result, (estimate, defects, label_err, lag), segments, dur, full_passage, g


def _advance(rot: _Rotation, c: dict) -> dict:
    """One loop iteration: one region segment from the state `c`, checked; the next
    state, or the same segment again at a tighter tolerance.

    A segment that breaks an invariant is solved again from its start at a tighter
    tolerance, up to MAX_RETRIES times, before the point fails: near the wall corners the
    field's derivatives are unbounded and an embedded error estimate can accept a step
    that crossed the boundary and came back, or stepped the wrong way. Its steps are
    counted."""
    c = _segment_start(rot, c)
    seg, _, _ = _solve_segment(rot, c)
    result, (estimate, defects, label_err, lag), segments, dur, full_passage, g = (
        _check_segment(rot, c, seg))
    hit, layer = seg.hit, c["layer"]
    invariant = ((result >= CODE_LAYER_TIME) & (result <= CODE_LABEL)) | (
        result == CODE_ERROR_ESTIMATE)
    retry = rot.events & rot.adaptive & invariant & (c["retry"] < MAX_RETRIES)
    acc = c["accepted"] + seg.accepted
    rej = c["rejected"] + seg.rejected
    if _DEBUG:
        jax.debug.print("seg layer={} entered={} hit={} t0={} dur={} T={} s0={} s1={} g={} "
                        "res={} acc={} rej={} code={}", layer, c["entered"], hit, c["t"],
                        dur, rot.t_layer, c["s"], seg.s1, g, result, seg.accepted,
                        seg.rejected, seg.code)
    mean_step = dur / jnp.maximum(seg.accepted, 1).astype(jnp.float64)
    dt_region = jnp.where(
        (seg.accepted > 0) & (mean_step > 0),
        c["dt_region"].at[layer.astype(jnp.int64)].set(mean_step), c["dt_region"],
    )
    new = dict(
        t=seg.t1, s=seg.s1, layer=jnp.where(hit, ~layer, layer), entered=hit, result=result,
        accepted=acc, rejected=rej,
        crossings=c["crossings"] + hit.astype(jnp.int64), segments=segments,
        extra_starts=seg.extra_starts, extra_evals=seg.extra_evals,
        residual=jnp.where(hit, jnp.maximum(c["residual"], jnp.abs(g) * rot.L),
                           c["residual"]),
        dt_region=dt_region,
        passage=jnp.where(full_passage,
                          jnp.maximum(c["passage"], jnp.abs(dur / rot.t_layer - 1.0)),
                          c["passage"]),
        retry=jnp.zeros((), jnp.int64), retries=c["retries"], estimate=estimate,
        defects=defects, label_err=label_err, lag=lag,
    )
    again = dict(c, accepted=acc, rejected=rej,
                 extra_starts=seg.extra_starts + 1, extra_evals=seg.extra_evals,
                 retry=c["retry"] + 1, retries=c["retries"] + 1)
    return jax.tree.map(lambda a, b: jnp.where(retry, a, b), again, new)


def _outputs(rot: _Rotation, out: dict) -> dict:
    """The rotation's result (physical plane coordinates, NaN where it failed) and its
    statistics, from the final loop state."""
    per_step, per_start = rot.info.per_step, rot.info.per_start
    if per_step is None:
        nfev = -jnp.ones((), jnp.int64)
    else:
        nfev = (
            per_step * (out["accepted"] + out["rejected"])
            + per_start * (out["segments"] + out["extra_starts"]) + out["extra_evals"]
        )
    L = rot.L
    ok = out["result"] == 0
    nan = jnp.array(jnp.nan, jnp.float64)
    return dict(
        u=jnp.where(ok, L * out["s"][0], nan), y=jnp.where(ok, L * out["s"][1], nan),
        result=out["result"], accepted=out["accepted"], rejected=out["rejected"], nfev=nfev,
        # (a pole, L = 0, is a fixed point and crosses nothing: its stand-in's crossings
        # are not the point's)
        crossings=jnp.where(L > 0, out["crossings"], 0), segments=out["segments"],
        residual=out["residual"],
        passage=out["passage"], retries=out["retries"], estimate=out["estimate"],
    )


def rotate_plane_unchecked(
    u, y, w, eps, theta, rtol, atol, dt, max_segments, *, solver: str = "tsit5",
    adaptive: bool = True, events: bool = True, max_steps: int = MAX_STEPS,
    root_finder: optx.AbstractRootFinder = ROOT_FINDERS["newton"],
    locate: AbstractLocate = LOCATE_MODES["interpolate"],
):
    """Integrate one point (scalars `u, y, w`) through a rotation by `theta`.

    No input checks; jit/vmap-friendly. `eps, theta, rtol, atol, dt, max_segments` may be
    traced; `solver, adaptive, events, max_steps, root_finder, locate` are static
    (`root_finder`: an optimistix root finder; `locate`: an `AbstractLocate`). With
    `adaptive=True` the PID controller uses `rtol, atol` (`dt` ignored); with
    `adaptive=False` the step is the constant `dt`. The solve runs in the scaled plane
    coordinates `(u, y)/L`, in which every cross-section has the same flow, so `rtol` and
    `atol` are relative to the cross-section's half-length `L` (a point near a pole is
    integrated as accurately, relative to its orbit, as one at the equator).

    Steps: `_initial_state`, then per region segment (`_advance`) `_segment_start`,
    `_solve_segment` (with the `locate` strategy's `refine`), `_check_segment` and the
    retry rule, in a `lax.while_loop` until `theta` is used up; `_outputs`.

    **Returns:** a dict of scalars: `u, y, result, accepted, rejected, nfev, crossings,
    segments, residual, passage, retries, estimate`.
    """
    rot = _Rotation(w, eps, theta, rtol, atol, dt, max_segments, solver=solver,
                    adaptive=adaptive, events=events, max_steps=max_steps,
                    root_finder=root_finder, locate=locate)
    init = _initial_state(rot, u, y)
    body = functools.partial(_advance, rot)
    if events:
        out = lax.while_loop(lambda c: (c["t"] < rot.theta) & (c["result"] == 0), body, init)
    else:
        out = body(init)
    return _outputs(rot, out)


#: Print every segment (region, duration, start and end point, result) from inside the
#: compiled loop: a static switch for debugging; set before the first call.
_DEBUG = False

_STATIC = ("solver", "adaptive", "events", "max_steps", "root_finder", "locate")


def _plane_batch(u, y, w, eps, theta, rtol, atol, dt, max_segments, **static):
    key = tuple(static[k] for k in _STATIC)
    _TRACES[key] = _TRACES.get(key, 0) + 1
    one = functools.partial(rotate_plane_unchecked, **static)
    return jax.vmap(one, in_axes=(0, 0, 0) + (None,) * 6)(
        u, y, w, eps, theta, rtol, atol, dt, max_segments
    )


_plane_batch_jit = jax.jit(_plane_batch, static_argnames=_STATIC)


def _period_batch(pts, protocol, periods, rtol, atol, dt, max_segments, static):
    """`periods` periods on one padded batch `(n, 3)`: a Python loop over rotations, each
    one call of the compiled rotation (`_plane_batch_jit`, shared with `rotate`); stats
    summed, the first failure code kept; failed points stay NaN."""
    n = pts.shape[0]
    zero = np.zeros(n, np.int64)
    st = dict(result=zero.copy(), accepted=zero.copy(), rejected=zero.copy(),
              nfev=zero.copy(), crossings=zero.copy(), segments=zero.copy(),
              residual=np.zeros(n), passage=np.zeros(n), retries=zero.copy())
    p = jnp.asarray(pts)
    for _ in range(periods):
        for axis, eps, theta in protocol.steps():
            # failed points (NaN) ride along as a harmless point; `_finish` NaNs them
            p = jnp.where(jnp.asarray(st["result"] != 0)[:, None],
                          jnp.array([0.0, -0.5, 0.0]), p)
            u, yy, w = to_plane(p, axis)
            r = _plane_batch_jit(u, yy, w, eps, theta, rtol, atol, dt, max_segments, **static)
            res = np.asarray(r["result"])
            st["result"] = np.where(st["result"] != 0, st["result"], res)
            st["residual"] = np.maximum(st["residual"], np.asarray(r["residual"]))
            st["passage"] = np.maximum(st["passage"], np.asarray(r["passage"]))
            for k in ("accepted", "rejected", "nfev", "crossings", "segments", "retries"):
                st[k] = st[k] + np.asarray(r[k])
            p = from_plane(r["u"], r["y"], w, axis)
    if _SOLVER_TABLE[static["solver"]].per_step is None:
        st["nfev"] = -np.ones(n, np.int64)
    return np.asarray(p), st


# --------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------


def _check_solver(solver: str) -> str:
    if solver not in _SOLVER_TABLE:
        raise ValueError(f"unknown solver {solver!r}: expected one of {SOLVERS}")
    return solver


def _options(solver, rtol, atol, dt, events, max_steps, max_segments, root_finder, locate):
    _check_solver(solver)
    info = _SOLVER_TABLE[solver]
    root_finder = _strategy(root_finder, ROOT_FINDERS, optx.AbstractRootFinder, "root finder")
    if locate is None:
        # (the implicit Kvaerno5 cannot take a lone step; fixed-step solves keep the
        # dense output, whose crossing error does not change the order that the
        # convergence study measures)
        locate = "interpolate" if (not info.explicit or dt is not None) else "step"
    locate = _strategy(locate, LOCATE_MODES, AbstractLocate, "locate mode")
    if locate.lone_steps and not info.explicit:
        raise ValueError(f"locate={type(locate).__name__}() takes lone solver steps and "
                         f"needs an explicit solver: use 'interpolate' or 'resolve' with "
                         f"{solver}")
    if dt is None:
        if not info.adaptive:
            raise ValueError(
                f"solver {solver!r} has no error estimate: give a fixed step dt, or use one "
                f"of {ADAPTIVE_SOLVERS}"
            )
        for name, v in (("rtol", rtol), ("atol", atol)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if rtol < 1e-15:
            raise ValueError(f"rtol must be >= 1e-15 in float64, got {rtol!r}")
    elif not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    if int(max_steps) != max_steps or max_steps < 1:
        raise ValueError(f"max_steps must be a whole number >= 1, got {max_steps!r}")
    if int(max_segments) != max_segments or max_segments < 1:
        raise ValueError(f"max_segments must be a whole number >= 1, got {max_segments!r}")
    static = dict(solver=solver, adaptive=dt is None, events=bool(events),
                  max_steps=int(max_steps), root_finder=root_finder, locate=locate)
    f64 = lambda v: jnp.asarray(v, jnp.float64)
    traced = (f64(rtol), f64(atol), f64(1.0 if dt is None else dt),
              jnp.asarray(int(max_segments), jnp.int64))
    return static, traced


def check_options(solver: str = "tsit5", rtol=1e-10, atol=1e-12, dt=None,
                  events: bool = True, max_steps: int = MAX_STEPS,
                  max_segments: int = MAX_SEGMENTS,
                  root_finder: optx.AbstractRootFinder | str = "newton",
                  locate: AbstractLocate | str | None = None) -> None:
    """Raise `ValueError` (one line, naming the option) unless the options of
    `rotate_with_stats` are valid together; the names of `LOCATE_MODES` and `ROOT_FINDERS`
    are accepted for the strategy objects."""
    _options(solver, rtol, atol, dt, events, max_steps, max_segments, root_finder, locate)


#: Batch shapes: at most `MIN_BATCH` points run as one batch of `MIN_BATCH`, up to
#: `CHUNK` as the next power of two, more in chunks of `CHUNK` (the last one padded), so
#: that a new number of points rarely means a new compilation.
MIN_BATCH = 128
CHUNK = 4096


def _batch_size(n: int) -> int:
    if n <= MIN_BATCH:
        return MIN_BATCH
    if n <= CHUNK:
        return 1 << (n - 1).bit_length()
    return CHUNK


def _batched(run, flat):
    """Apply `run` (padded batch -> (points, stats dict)) to `flat` `(n, 3)` in padded
    batches; return the points and stats of the `n` real points."""
    n = len(flat)
    size = _batch_size(n)
    outs, stats = [], []
    for start in range(0, max(n, 1), size):
        chunk = flat[start:start + size]
        m = len(chunk)
        pad = np.broadcast_to(chunk[:1] if m else np.array([[0.0, -0.5, 0.0]]),
                              (size - m, 3))
        o, st = run(np.concatenate([chunk, pad]) if size > m else chunk)
        outs.append(o[:m])
        stats.append({k: np.asarray(v)[:m] for k, v in st.items() if k not in ("u", "y")})
    out = np.concatenate(outs)
    return out, {k: np.concatenate([st[k] for st in stats]) for k in stats[0]}


def _finish(pts_shape, points, st, raise_on_failure) -> IntegrationResult:
    lead = pts_shape[:-1]
    points = np.array(points, dtype=np.float64)
    points[np.asarray(st["result"]) != 0] = np.nan
    res = IntegrationResult(
        points=points.reshape(pts_shape),
        success=(np.asarray(st["result"]) == 0).reshape(lead),
        result=np.asarray(st["result"]).reshape(lead),
        accepted_steps=np.asarray(st["accepted"]).reshape(lead),
        rejected_steps=np.asarray(st["rejected"]).reshape(lead),
        nfev=np.asarray(st["nfev"]).reshape(lead),
        crossings=np.asarray(st["crossings"]).reshape(lead),
        segments=np.asarray(st["segments"]).reshape(lead),
        crossing_residual=np.asarray(st["residual"]).reshape(lead),
        passage_error=np.asarray(st["passage"]).reshape(lead),
        retries=np.asarray(st["retries"]).reshape(lead),
        njev=np.zeros(lead, np.int64),
    )
    if raise_on_failure and not res.success.all():
        msgs = res.messages()
        raise RuntimeError(
            f"diffrax integration failed for {len(msgs)} of {res.success.size} points: "
            + "; ".join(msgs[:3])
        )
    return res


def rotate_with_stats(
    points, axis: str, eps, theta, *, solver: str = "tsit5", rtol=1e-10, atol=1e-12,
    events: bool = True, dt=None, max_steps: int = MAX_STEPS,
    max_segments: int = MAX_SEGMENTS,
    root_finder: optx.AbstractRootFinder | str = "newton",
    locate: AbstractLocate | str | None = None, raise_on_failure: bool = True,
) -> IntegrationResult:
    """Integrate points through a rotation about `axis`; return points and statistics.

    **Arguments:**

    - `points`: array of shape `(..., 3)`, points of the half-full tumbler.
    - `axis`: `"z"` or `"x"`; `eps`: layer depth in `(0, 1)`; `theta`: angle (radians) `>= 0`.
    - `solver`: one of `SOLVERS` (`"tsit5"`, `"dopri5"`, `"dopri8"`, `"kvaerno5"`, `"bosh3"`
      adaptive; `"euler"`, `"heun"`, `"midpoint"`, `"ralston"` fixed-step only).
    - `rtol`, `atol`: PID controller tolerances (used when `dt is None`).
    - `events`: `True` (default) integrates one region at a time with event location;
      `False` integrates the discontinuous field straight through (for comparison).
    - `dt`: a fixed step size: if given, the solve uses `ConstantStepSize` with this step
      (the step before a crossing is shortened by the event location).
    - `max_steps`: solver steps per segment (static; a new value recompiles).
    - `max_segments`: cap on region segments per rotation; the effective cap is the
      smaller of this and the bound `2*ceil(theta/(eps*pi)) + 4` (each orbit spends
      `eps*pi` in the layer, so it crosses at most twice per `eps*pi`).
    - `root_finder`: the event's root finder, an `optimistix.AbstractRootFinder`
      (`ROOT_FINDERS` names two `SafeguardedNewton`s: `"newton"`, the default, Newton
      safeguarded by bisection on the step's bracket, and `"bisection"`; both accept a
      zero at an end of the bracket and return a result code instead of raising,
      tolerance 1e-14 in time). Not used by `Step`.
    - `locate`: how the crossing point is computed, an `AbstractLocate` (`LOCATE_MODES`
      names them): `Interpolate()` (`"interpolate"`) takes diffrax's dense output at the
      root of the event condition (cheap; the dense output's order); `Step()` (`"step"`)
      stops at the end of the step past the crossing and finds the crossing by Newton
      iterations in time, each one solver step back from that point (about 4 extra steps
      per crossing); `Resolve()` (`"resolve"`) re-integrates the segment up to the
      dense-output event time and steps onto the boundary along the flow (twice the
      steps of the segments that end in a crossing). `None` (default): `Step()`
      (`Interpolate()` for the implicit Kvaerno5, which cannot take a lone step, and for
      fixed-step solves). Why `Step` by default: Dopri8's dense output is of lower order
      than its steps, and at near-tangential crossings (grazing orbits, the orbit centre)
      a crossing located on the dense output fails far more often.
    - `raise_on_failure`: raise `RuntimeError` if any point failed (default); otherwise
      failed points are NaN and flagged in the result.

    **Returns:** an `IntegrationResult` (NumPy).
    """
    model.check_axis(axis)
    model.check_points(points)
    model.check_eps(eps)
    model.check_theta(theta)
    static, (rt, at, dtv, ms) = _options(solver, rtol, atol, dt, events, max_steps,
                                         max_segments, root_finder, locate)
    p = np.asarray(points, dtype=np.float64)
    flat = p.reshape(-1, 3)

    def run(chunk):
        u, y, w = to_plane(jnp.asarray(chunk), axis)
        r = _plane_batch_jit(u, y, w, jnp.float64(eps), jnp.float64(theta), rt, at, dtv, ms,
                             **static)
        return np.asarray(from_plane(r["u"], r["y"], w, axis)), r

    out, r = _batched(run, flat)
    return _finish(p.shape, out, r, raise_on_failure)


def period_map_with_stats(
    points, protocol: Protocol, periods: int = 1, *, solver: str = "tsit5",
    rtol=1e-10, atol=1e-12, events: bool = True, dt=None, max_steps: int = MAX_STEPS,
    max_segments: int = MAX_SEGMENTS,
    root_finder: optx.AbstractRootFinder | str = "newton",
    locate: AbstractLocate | str | None = None, raise_on_failure: bool = True,
) -> IntegrationResult:
    """`periods` periods of the blinking `protocol` (its rotations in its order),
    integrated; statistics summed over all rotations. Each rotation is one call of the
    compiled rotation shared with `rotate_with_stats` (changing `periods` does not recompile).
    Options as in `rotate_with_stats`.

    **Returns:** an `IntegrationResult` (NumPy).
    """
    check_protocol(points, protocol, periods)
    static, (rt, at, dtv, ms) = _options(solver, rtol, atol, dt, events, max_steps,
                                         max_segments, root_finder, locate)
    p = np.asarray(points, dtype=np.float64)
    f64 = jnp.float64

    proto = jax.tree_util.tree_map(f64, protocol)

    def run(chunk):
        return _period_batch(chunk, proto, int(periods), rt, at, dtv, ms, static)

    out, st = _batched(run, p.reshape(-1, 3))
    return _finish(p.shape, out, st, raise_on_failure)


rotate, period_map = points_only(rotate_with_stats, period_map_with_stats)
