"""scipy reference integrator: `solve_ivp` with terminal events at `y = -delta` and restarts.

This is the baseline a user would otherwise write, and an integration path independent of
diffrax (it imports only the tolerance constants and invariant formulas of
`tumbler_ode.integrators.diffrax_ivp`): one region at a time (the field of that region is
smooth), a terminal event on the boundary function stops
the solve at the boundary, and the solve restarts in the other region from the located
point. It follows `tumbler_ode.integrators.diffrax_ivp.rotate_plane_unchecked`:

- the solve runs in the scaled plane coordinates `(U, Y) = (u, y)/L` with the model at
  `w = 0` (`L = 1`); a pole (`L = 0`) is a fixed point. The right-hand side is
  `model.velocity_plane(U, Y, 0, eps, region, continued=True)` with NumPy scalars;
- the event is `g = model.boundary_plane(U, Y, 0, eps)` (signed continuation past the
  wall), offset by its start value where that lies a rounding error on the wrong side;
  the layer ends where `g` falls to `<= 0` (direction -1: the boundary and the wall
  corners belong to the bulk), the bulk where `g` rises through 0 (direction +1);
- a layer segment starts at `U >= -1 + ENTRY_NUDGE`, `Y <= 0`, and where its entry was
  located in the bulk by more than the region check's `d_tol`, where its bulk circle enters
  the layer (`bulk_entry`; see `integrate._segment_start`);
- the controller's atol is at least `ATOL_FLOOR * rtol` (`controller_atol`).

Never silent: at every segment end the model's invariants are checked with the
tolerances of `integrate` (a full layer passage lasts `eps*pi`, a bulk arc at most `pi`,
the point stays in the half ball, a segment ending at `theta` ends in its own region); a
segment that breaks one is solved again at a `RETRY_FACTOR` tighter tolerance up to
`MAX_RETRIES` times, then the point fails (NaN, `success=False`, a message). So do points
with more than `2*ceil(theta/(eps*pi)) + 4` segments (chattering at an orbit centre) or
more than `MAX_NFEV` right-hand-side evaluations in one rotation.

Methods: any `solve_ivp` method; the project uses `"RK45"`, `"DOP853"`, `"Radau"`, `"LSODA"`.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.integrate import solve_ivp

from tumbler_ode.core import model
from tumbler_ode.core.exact import check_protocol  # noqa: E402
from tumbler_ode.core.protocol import Protocol  # noqa: E402
from tumbler_ode.integrators.diffrax_ivp import (
    ENTRY_NUDGE,
    ESTIMATE_FRACTION,
    FIXED_FRACTION,
    MAX_RETRIES,
    RETRY_FACTOR,
    bulk_entry,
    controller_atol,
    invariant_tolerances,
    local_speed,
    orbit_label,
    orbit_r,
    passage_defects,
    shear_lag,
)
from tumbler_ode.integrators.result import (  # noqa: E402
    CODE_BULK_TIME,
    CODE_ERROR_ESTIMATE,
    CODE_LABEL,
    CODE_LAYER_TIME,
    CODE_NONFINITE,
    CODE_NOT_LOCATED,
    CODE_OUTSIDE,
    CODE_SOLVER,
    CODE_TOO_MANY_EVALUATIONS,
    CODE_TOO_MANY_SEGMENTS,
    CODE_WRONG_REGION,
    IntegrationResult,
    combine,
    empty_result,
    error_bound,
    points_only,
)

__all__ = ["METHODS", "rotate", "rotate_with_stats", "period_map", "period_map_with_stats",
           "rotate_point_plane"]

METHODS = ("RK45", "DOP853", "Radau", "LSODA")

#: Upper bound on region segments in one rotation (guards against chattering); the
#: effective cap is the smaller of this and `2*ceil(theta/(eps*pi)) + 4` (every orbit
#: spends `eps*pi` in the layer, so it crosses at most twice per `eps*pi`).
MAX_SEGMENTS = 100_000
#: Upper bound on right-hand-side evaluations in one rotation of one point (a point that
#: needs more fails instead of running for minutes, e.g. near an orbit centre).
MAX_NFEV = 200_000
#: scipy's smallest accepted rtol (it warns and raises smaller ones to this).
_RTOL_MIN = 100.0 * float(np.finfo(np.float64).eps)
_TINY = float(np.finfo(np.float64).tiny)


#: The result code of each failure message of `rotate_point_plane` (by its start).
_CODES = (
    ("more than ", CODE_TOO_MANY_EVALUATIONS),   # evaluations (segments: below)
    ("solve_ivp:", CODE_SOLVER),
    ("the solve returned a non-finite", CODE_NONFINITE),
    ("the point left the half ball", CODE_OUTSIDE),
    ("a located crossing lies off", CODE_NOT_LOCATED),
    ("a segment ended outside", CODE_WRONG_REGION),
    ("the orbit label changed", CODE_LABEL),
    ("a layer passage lasted", CODE_LAYER_TIME),
    ("a layer segment lasted", CODE_LAYER_TIME),
    ("a bulk arc lasted", CODE_BULK_TIME),
    ("the error estimate", CODE_ERROR_ESTIMATE),
)


def _code_of(msg: str) -> int:
    if not msg:
        return 0
    if msg.startswith("more than") and "segments" in msg:
        return CODE_TOO_MANY_SEGMENTS
    for start, code in _CODES:
        if msg.startswith(start):
            return code
    return CODE_SOLVER


def _check_method(method):
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"unknown scipy method {method!r}: expected one of {METHODS}")


class _TooManyEvaluations(Exception):
    pass


#: Longest guard time at a segment's start (see `_guard_time`); a crossing located at
#: the guard's end instead of on the boundary is caught by the residual check.
_GUARD_MAX = 1e-7


def _guard_time(s, eps, layer, side):
    """How long (segment time) the boundary function's change along the region's field
    from `s` stays below its rounding noise (0 where the field heads out of the region,
    or at a wall corner)."""
    U, Y = float(s[0]), float(s[1])
    a = 1.0 - U * U
    if a == 0.0:
        return 0.0
    dg_du = -eps * U / math.sqrt(abs(a))
    du, dy, _ = model.velocity_plane(U, Y, 0.0, eps, layer, continued=True)
    gdot = dg_du * float(du) + float(dy)
    if not side * gdot > 0.0:
        return 0.0
    noise = 1e3 * float(np.finfo(np.float64).eps) * (1.0 + abs(dg_du))
    return min(noise / abs(gdot), _GUARD_MAX)


def _segment_event(s, eps, layer):
    """The terminal event of a segment that starts at `s` in the region `layer`: the
    boundary function, offset by its start value where that lies on the wrong side (a
    located crossing a rounding error short of the boundary: scipy sees an event only as a
    sign change between step ends, so a condition starting on the wrong side would never
    fire). Near the start the condition is put strictly on its own side: scipy counts a
    step from exactly 0 to the firing side as an event, and its root finder then converges
    into the rounding noise of g at t ~ 0 (a first bulk step longer than a grazing orbit's
    short bulk arc lands back in the layer). The guard lasts while the flow's own motion of
    g is below g's rounding noise, and only where the flow leaves the boundary into the
    region (else the exit at t ~ 0, e.g. at the exit corner, is real)."""
    c0 = float(model.boundary_plane(s[0], s[1], 0.0, eps))
    off = min(c0, 0.0) if layer else max(c0, 0.0)
    side = 1.0 if layer else -1.0
    t_guard = _guard_time(s, eps, layer, side)

    def event(t_rel, q, off=off, side=side, t_guard=t_guard):
        e = float(model.boundary_plane(q[0], q[1], 0.0, eps)) - off
        if t_rel <= t_guard:
            return side * max(side * e, _TINY)
        return e

    event.terminal = True  # type: ignore[attr-defined]
    event.direction = -1.0 if layer else 1.0  # type: ignore[attr-defined]
    return event


def _violation(s, s1, g1, dur, hit, layer, entered, eps, tols) -> str:
    """The first invariant that the segment from `s` to `s1` (boundary function `g1` at
    its end, duration `dur`) breaks, as a message; `""` if none (tolerances `tols` of
    `diffrax_ivp.invariant_tolerances`)."""
    t_margin, d_tol, y_tol, label_tol = tols
    t_layer = eps * math.pi
    if not np.all(np.isfinite(s1)):
        return "the solve returned a non-finite point"
    if s1[0] * s1[0] + s1[1] * s1[1] > (1.0 + d_tol) ** 2 or s1[1] > y_tol:
        return "the point left the half ball or rose above the free surface"
    if hit and abs(g1) > d_tol:
        return "a located crossing lies off the boundary"
    if not hit and (g1 < -d_tol if layer else g1 > d_tol):
        return ("a segment ended outside the region it was integrated in (a crossing "
                "was missed)")
    if not abs(float(orbit_label(s1[0], s1[1], eps, layer))
               - float(orbit_label(s[0], s[1], eps, layer))) <= label_tol:
        return "the orbit label changed along a segment (the solve left its orbit)"
    if layer and entered and hit and abs(dur - t_layer) > t_margin * t_layer:
        return (f"a layer passage lasted {dur:.6g}, not eps*pi = {t_layer:.6g} (a "
                "crossing was missed, or the solve stalled)")
    if layer and dur > (1.0 + t_margin) * t_layer:
        return "a layer segment lasted longer than eps*pi (a crossing was missed)"
    if not layer and dur > (1.0 + t_margin) * math.pi:
        return "a bulk arc lasted longer than pi (a crossing was missed)"
    return ""


def _start(u, y, L, eps, theta, tol):
    """`(s, layer, entered, fixed)` of a rotation's start: the scaled point, its region,
    whether it enters the layer at `t = 0`, and whether it is returned as the fixed point.

    The region is decided in the integrated (scaled) coordinates; a point exactly on the
    boundary belongs to the bulk, but where the bulk flow carries it into the layer (the
    entry side u < 0, the entry corner included) it starts in the layer (a crossing at
    t = 0, not counted). The fixed point: see `diffrax_ivp.FIXED_FRACTION` (the same rule)."""
    s = np.array([u / L, y / L], dtype=np.float64)
    g0 = float(model.boundary_plane(s[0], s[1], 0.0, eps))
    entered = g0 == 0.0 and s[0] < 0.0
    layer = g0 > 0.0 or entered
    fixed = float(orbit_r(s[0], s[1], eps, layer)) <= 0.5 * FIXED_FRACTION * float(
        error_bound(tol, theta, eps))
    return s, layer, entered, fixed


def _counted_rhs(eps, region, nfev_total):
    """The region's field (scaled plane coordinates, continued past the wall), counting its
    evaluations in `nfev_total[0]` (shared by both regions of a rotation) and raising
    `_TooManyEvaluations` past MAX_NFEV."""
    def rhs(_t, s):
        nfev_total[0] += 1
        if nfev_total[0] > MAX_NFEV:
            raise _TooManyEvaluations
        du, dy, _ = model.velocity_plane(s[0], s[1], 0.0, eps, region, continued=True)
        return np.array([du, dy], dtype=np.float64)
    return rhs


def _layer_start(s, entered, eps, g, d_tol):
    """A layer segment's start (see `integrate._segment_start`): where an entry was
    located in the bulk by more than `d_tol` (`g`: its boundary function), where its bulk
    circle enters the layer (`bulk_entry`); then at `U >= -1 + ENTRY_NUDGE`, `Y <= 0`."""
    if entered and g < -d_tol:
        s = np.asarray(bulk_entry(s, eps), dtype=np.float64)
    return np.array([max(s[0], -1.0 + ENTRY_NUDGE), min(s[1], 0.0)])


def _run_segment(rhs, s, span, method, rtol, atol, fac, event):
    """`solve_ivp` of one segment from `s` over `span` (time relative to the segment's
    start: the field is autonomous, so event times stay O(orbit period) however large
    theta is), at the tolerances times `fac`. **Returns:** `(sol, steps, njev, message)`;
    the message is `""` unless the solve failed."""
    try:
        sol = solve_ivp(rhs, (0.0, span), s, method=method,
                        rtol=max(rtol * fac, _RTOL_MIN),
                        atol=float(controller_atol(rtol, atol)) * fac, events=event)
    except _TooManyEvaluations:
        return None, 0, 0, f"more than {MAX_NFEV} right-hand-side evaluations in one rotation"
    msg = f"solve_ivp: {sol.message}" if sol.status < 0 else ""
    return sol, len(sol.t) - 1, int(getattr(sol, "njev", 0) or 0), msg


def _segment_end(sol, t, theta):
    """`(hit, dur, s1, t1)` of a finished `solve_ivp` segment that started at time `t`:
    whether it ended at the event, its duration, end point and end time."""
    hit = sol.status == 1 and sol.t_events[0].size > 0
    if hit:
        dur = float(sol.t_events[0][0])
        return True, dur, np.asarray(sol.y_events[0][0], dtype=np.float64), min(t + dur, theta)
    return False, theta - t, np.asarray(sol.y[:, -1], dtype=np.float64), theta


def rotate_point_plane(u, y, w, eps, theta, method="DOP853", rtol=1e-12, atol=1e-14):
    """Integrate one point through a rotation by `theta` in plane coordinates.

    `rtol` and `atol` apply to the scaled coordinates `(u, y)/L` (relative to the
    cross-section's half-length `L`, as in `tumbler_ode.integrators.diffrax_ivp`).

    **Returns:** `(u, y, nfev, njev, crossings, success, max_residual, message, steps,
    retries)`; `u, y` are NaN if the solve failed.
    """
    eps, theta = float(eps), float(theta)
    L = math.sqrt(float(model.half_length_sq(float(w))))
    if L == 0.0 or theta == 0.0:  # a pole is a fixed point
        return float(u), float(y), 0, 0, 0, True, 0.0, "", 0, 0
    t_layer = eps * math.pi
    tols = tuple(float(v) for v in invariant_tolerances(max(rtol, atol)))
    seg_cap = min(MAX_SEGMENTS, 2 * math.ceil(theta / t_layer) + 4)

    def gap(s):
        return float(model.boundary_plane(s[0], s[1], 0.0, eps))

    nfev_total = [0]
    rhs_of = {True: _counted_rhs(eps, True, nfev_total),
              False: _counted_rhs(eps, False, nfev_total)}
    s, layer, entered, fixed = _start(u, y, L, eps, theta, max(rtol, atol))
    if fixed:
        return float(u), float(y), 0, 0, 0, True, 0.0, "", 0, 0
    tol = max(rtol, atol)
    estimate_cap = ESTIMATE_FRACTION * float(error_bound(tol, theta, eps))
    defects = lag = label_err = 0.0
    t = 0.0
    njev = ncross = nsteps = segments = retries = 0
    resid = 0.0
    msg = ""
    retry = 0
    while t < theta:
        if layer:
            s = _layer_start(s, entered, eps, gap(s), tols[1])
        event = _segment_event(s, eps, layer)
        sol, steps, nj, msg = _run_segment(rhs_of[layer], s, theta - t, method, rtol, atol,
                                           RETRY_FACTOR ** retry, event)
        nsteps, njev = nsteps + steps, njev + nj
        if msg:
            break
        hit, dur, s1, t1 = _segment_end(sol, t, theta)
        g1 = gap(s1) if np.all(np.isfinite(s1)) else math.nan
        bad = _violation(s, s1, g1, dur, hit, layer, entered, eps, tols)
        if not bad:
            jump, t_def = passage_defects(s, s1, dur, eps, layer, entered, hit)
            d_lag, label_err1 = shear_lag(s, s1, dur, eps, layer, entered, hit, label_err)
            estimate = defects + float(jump) + float(t_def) + abs(lag + float(d_lag)) * float(
                local_speed(s1, eps, layer, hit))
            if not estimate <= estimate_cap:
                bad = ("the error estimate (label jumps, passage-time defects and the phase "
                       "lag of label errors) exceeded half the stated bound")
        if bad:
            if retry < MAX_RETRIES:  # solve the segment again, tighter
                retry += 1
                retries += 1
                continue
            msg = bad + f" (after {MAX_RETRIES} retries at tighter tolerances)"
            break
        retry = 0
        segments += 1
        defects += float(jump) + float(t_def)
        lag += float(d_lag)
        label_err = float(label_err1)
        t, s = t1, s1
        if hit:
            if t > 0.0:  # crossings are counted over (0, theta]
                ncross += 1
            resid = max(resid, abs(g1) * L)
            layer, entered = not layer, True
            if segments >= seg_cap and t < theta:
                msg = (f"more than {seg_cap} region segments (the cap "
                       "min(MAX_SEGMENTS, 2*ceil(theta/(eps*pi)) + 4))")
                break
        else:
            entered = False
    ok = not msg
    if ok:
        uo, yo = L * float(s[0]), L * float(s[1])
    else:
        uo = yo = math.nan
    return uo, yo, nfev_total[0], njev, ncross, ok, resid, msg, nsteps, retries


def rotate_with_stats(points, axis: str, eps, theta, *, method="DOP853", rtol=1e-10, atol=1e-12,
           raise_on_failure: bool = True) -> IntegrationResult:
    """Rotate points about `axis` by `theta` with scipy `solve_ivp` and event location.

    **Arguments:** as `tumbler_ode.core.exact.rotate`, plus `method` (a `solve_ivp` method,
    one of `METHODS`), `rtol`, `atol`, and `raise_on_failure` (default: raise
    `RuntimeError` if a solve failed; otherwise the failure is reported in the result's
    `success`, `result` and `details`, and the point is NaN).

    **Returns:** an `IntegrationResult` (NumPy; `accepted_steps` are scipy's steps,
    `rejected_steps` and `passage_error` are not reported and are 0).
    """
    model.check_axis(axis)
    model.check_points(points)
    model.check_eps(eps)
    model.check_theta(theta)
    _check_method(method)
    p = np.array(points, dtype=np.float64)
    flat = p.reshape(-1, 3)
    n = len(flat)
    t0 = time.perf_counter()
    u, y, w = model.to_plane(flat, axis)
    ou, oy = np.empty(n), np.empty(n)
    ints = {k: np.zeros(n, np.int64) for k in ("nfev", "njev", "crossings", "result",
                                                "steps", "retries", "segments")}
    resid = np.zeros(n)
    details = []
    for i in range(n):
        res = rotate_point_plane(u[i], y[i], w[i], float(eps), float(theta), method, rtol, atol)
        ou[i], oy[i] = res[0], res[1]
        ints["nfev"][i], ints["njev"][i], ints["crossings"][i] = res[2], res[3], res[4]
        resid[i], ints["steps"][i], ints["retries"][i] = res[6], res[8], res[9]
        ints["result"][i] = _code_of(res[7]) if not res[5] else 0
        ints["segments"][i] = res[4] + 1 if res[5] else 0
        if not res[5]:
            details.append(f"point {i}: {res[7]}")
    out = np.asarray(model.from_plane(ou, oy, w, axis))
    ok = ints["result"] == 0
    out[~ok] = np.nan
    lead = p.shape[:-1]
    r = IntegrationResult(
        points=out.reshape(p.shape), success=ok.reshape(lead),
        result=ints["result"].reshape(lead), accepted_steps=ints["steps"].reshape(lead),
        rejected_steps=np.zeros(lead, np.int64), nfev=ints["nfev"].reshape(lead),
        crossings=ints["crossings"].reshape(lead), segments=ints["segments"].reshape(lead),
        crossing_residual=resid.reshape(lead), passage_error=np.zeros(lead),
        retries=ints["retries"].reshape(lead), njev=ints["njev"].reshape(lead),
        wall_time=time.perf_counter() - t0, details=tuple(details))
    return r.raise_on_failure("scipy solve") if raise_on_failure else r


def period_map_with_stats(points, protocol: Protocol, periods: int = 1, *, method="DOP853",
               rtol=1e-10, atol=1e-12, raise_on_failure: bool = True) -> IntegrationResult:
    """`periods` periods of the blinking `protocol` with the scipy integrator; failed
    points stay NaN and are not integrated on. Options as in `rotate_with_stats`.

    **Returns:** an `IntegrationResult` (NumPy), statistics summed over the rotations.
    """
    check_protocol(points, protocol, periods)
    _check_method(method)
    p = np.array(points, dtype=np.float64)
    shape = p.shape
    acc = empty_result(p.reshape(-1, 3))
    for _ in range(int(periods)):
        for axis, eps, theta in protocol.steps():
            alive = np.asarray(acc.success).copy()
            step = rotate_with_stats(acc.points[alive], axis, eps, theta, method=method, rtol=rtol,
                          atol=atol, raise_on_failure=False)
            acc = combine(acc, step, alive)
    lead = shape[:-1]
    acc = acc._replace(**{k: np.reshape(v, lead)  # type: ignore[arg-type]  # ndarray fields only
                          for k, v in acc._asdict().items()
                          if isinstance(v, np.ndarray) and k != "points"},
                       points=acc.points.reshape(shape))
    return acc.raise_on_failure("scipy solve") if raise_on_failure else acc


rotate, period_map = points_only(rotate_with_stats, period_map_with_stats)
