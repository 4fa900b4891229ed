"""`orbits`, `continue`, `manifolds`: periodic orbits on a shell, their continuation in a
parameter, and the stable and unstable manifolds of a hyperbolic periodic point;
`periodic-points`, an alias of `orbits`.

Thin wrappers over `tumbler_ode.analysis.periodic_orbits.periodic_orbits`,
`tumbler_ode.analysis.continuation.continue_orbit` and
`tumbler_ode.analysis.manifolds.manifold` / `homoclinic_points`: angles in degrees here,
radians in the library; every option is checked (one line naming it) before any work.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Annotated

import typer

from tumbler_ode import guard
from tumbler_ode.cli._common import (
    AllowLargeOpt,
    CLIError,
    Count,
    EpsOpt,
    ProgressOpt,
    Protocol,  # imported on first use
    RbarOpt,
    ThetaXDeg,
    ThetaZDeg,
    app,
    model,  # imported on first use
    note,
    np,  # imported on first use
    parse_angle,
    parse_count,
    parse_eps,
    parse_point,
    parse_rbar,
    show_estimate,
    stability,  # imported on first use
)

#: The worked example of issue 18 (the defaults of the three commands).
_TZ, _TX, _RBAR = 90.0, 90.0, 0.7


#: `--parameter` choices -> the library's parameter names.
_PARAMS = {"rbar": "rbar", "eps": "eps", "theta-z": "theta_z", "theta-x": "theta_x"}


#: What the search compiles with an empty compilation cache, in seconds on two idle cores:
#: a fixed part and a part per period searched (`--max-period`). Measured once and stored
#: here, for the estimate of a command line not run before with the cache on (after one
#: run, the estimate quotes that command line's own measured runs). Measured at (90, 90)
#: deg, Rbar 0.7, 16 seeds, as the CPU seconds of a cold run less those of a warm one (the
#: machine was loaded; compilation is mostly one thread, so CPU seconds are close to idle
#: wall seconds): --max-period 1: 44 programs, 13.3 s; --max-period 3: 75 programs, 17.5 s.
#: Issue 28's idle timing of --max-period 2 (24 s cold, 11.9 s warm) agrees: ~12 s.
_SEARCH_COMPILE_S = (11.2, 2.1)

PointOpt = Annotated[str | None, typer.Option(
    "--point", help="Start from this point 'x,y,z' (Newton on the shell) instead of a search.")]
KindOpt = Annotated[str, typer.Option(
    help="Which orbit of the search to take: elliptic, hyperbolic (trace > 2 or < -2), any.")]
IndexOpt = Annotated[int, typer.Option(
    help="Which of the matching orbits (0 = smallest longitude of its first point).")]
SeedsOpt = Annotated[int, Count("Seed points of the orbit search (per period).", "--seeds")]
IterOpt = Annotated[int, Count("Davidchack-Lai iterations per seed of the search (>= 0).",
                               "--iterations")]


def _protocol(theta_z_deg, theta_x_deg, eps, rbar):
    parse_angle(theta_z_deg, "--theta-z-deg")
    parse_angle(theta_x_deg, "--theta-x-deg")
    eps = parse_eps(eps)
    rbar = parse_rbar(rbar, eps)
    return Protocol.symmetric_deg(eps, theta_z_deg, theta_x_deg), eps, rbar


def _header(theta_z_deg, theta_x_deg, rbar, eps) -> str:
    return (f"theta_z = {theta_z_deg:g} deg, theta_x = {theta_x_deg:g} deg, Rbar = {rbar:g}, "
            f"eps = {eps:g}")


def _search_estimate(seeds: int, iterations: int, periods) -> guard.Estimate:
    """`periodic_orbits.search_estimate` (imported here: the estimate is shown before the
    search runs)."""
    from tumbler_ode.analysis import periodic_orbits as po  # lazy: not for --help

    return po.search_estimate(seeds, iterations, periods)


def _out_path(path, option: str, suffixes: tuple[str, ...]):
    if path is None:
        return None
    if not path.lower().endswith(suffixes):
        raise CLIError(f"{option} {path!r}: expected a {' or '.join(suffixes)} path")
    guard.check_output(path, "file", option)
    return path


def _parent(path) -> str:
    """Create the folder of an output file (`guard.check_output` allows a missing one)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return path


def _kind(kind: str) -> str:
    if kind not in stability.ORBIT_KINDS:
        raise CLIError(f"--kind {kind!r}: expected one of {list(stability.ORBIT_KINDS)}")
    return kind


def _search_opts(seeds, iterations, tol):
    seeds = model.check_int(seeds, "--seeds", 1)
    iterations = model.check_int(iterations, "--iterations", 0)
    tol = model.check_positive(tol, "--tol")
    return seeds, iterations, tol


def _start_orbit(rbar, protocol, period: int, kind: str, index: int, point, seeds: int,
                 iterations: int, tol: float, hint: str):
    """The starting `PeriodicOrbit`: Newton from `--point`, or the `index`-th orbit of the
    search with minimal period `period` and a stability class in `--kind`."""
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode.analysis import periodic_orbits as po

    if point is not None:
        q0 = np.asarray(point, dtype=np.float64)
        q, res = po.shell_newton(q0, rbar, protocol, period)
        if not (np.all(np.isfinite(q)) and res <= 1e-9):
            raise CLIError(f"--point {','.join(f'{v:g}' for v in point)}: Newton found no "
                           f"period-{period} point of shell --rbar {rbar:g} from it (residual "
                           f"{res:.3g}); give a point closer to one or search with --kind")
        o = po.orbit_report(q, rbar, protocol, period)
        if o.period != period:
            raise CLIError(f"--point: the orbit through it has minimal period {o.period}, "
                           f"not --period {period}")
        return o, 1
    orbs = [o for o in po.periodic_orbits(rbar, protocol, period, seeds=seeds,
                                          iterations=iterations, tol=tol)
            if o.period == period and o.kind in stability.ORBIT_KINDS[kind]]
    if not orbs:
        raise CLIError(f"no {kind} orbit of --period {period} found on --rbar {rbar:g} with "
                       f"--seeds {seeds}; try more --seeds or give --point x,y,z{hint}")
    if not 0 <= index < len(orbs):
        raise CLIError(f"--index {index}: only {len(orbs)} {kind} orbit(s) of period "
                       f"{period} found (0 .. {len(orbs) - 1})")
    return orbs[index], len(orbs)


def _parse_point_opt(point):
    if point is None:
        return None
    p = parse_point(point)
    model.check_points(np.asarray(p), name="--point")
    return p


def _plt():
    # lazy: matplotlib is heavy and only needed for a figure
    import matplotlib

    matplotlib.use("Agg")
    # lazy: matplotlib is heavy and only needed for a figure
    import matplotlib.pyplot as plt

    return plt


# --------------------------------------------------------------------------------------
# orbits
# --------------------------------------------------------------------------------------


@app.command("orbits")
def orbits_cmd(
    theta_z_deg: ThetaZDeg = _TZ,
    theta_x_deg: ThetaXDeg = _TX,
    rbar: RbarOpt = _RBAR,
    eps: EpsOpt = None,
    max_period: Annotated[int, Count(
        "Largest period k searched (periods 1..k).", "--max-period")] = 2,
    seeds: SeedsOpt = 16,
    iterations: IterOpt = 30,
    tol: Annotated[float, typer.Option(
        help="Keep orbits with |P^k(q) - q| <= tol at every point (> 0).")] = 1e-12,
    json_path: Annotated[str | None, typer.Option(
        "--json", help="Also write the orbits (all their points) to this .json file.")] = None,
    progress: ProgressOpt = True,
    allow_large: AllowLargeOpt = False,
) -> None:
    """Periodic orbits of period 1..k on a shell (Schmelcher-Diakonos / Davidchack-Lai
    search, Newton-polished), each once: period, stability class, trace of the 2x2
    Jacobian of P^k, rotation number (elliptic), residual and the orbit's first point."""
    max_period = model.check_int(max_period, "--max-period", 1)
    _orbits(theta_z_deg, theta_x_deg, rbar, eps, max_period, seeds, iterations, tol, json_path,
            progress, "--seeds/--max-period", allow_large)


def _orbits(theta_z_deg, theta_x_deg, rbar, eps, max_period: int, seeds, iterations, tol,
            json_path, progress: bool, option: str, allow_large: bool = False) -> None:
    """The `orbits` command after its own options are read (`periodic-points` too);
    `option` names the options the work estimate is refused for."""
    protocol, eps, rbar = _protocol(theta_z_deg, theta_x_deg, eps, rbar)
    seeds, iterations, tol = _search_opts(seeds, iterations, tol)
    json_path = _out_path(json_path, "--json", (".json",))
    fixed_s, per_period_s = _SEARCH_COMPILE_S
    show_estimate(_search_estimate(seeds, iterations, range(1, max_period + 1)), option,
                  allow_large, compile_guess_s=fixed_s + per_period_s * max_period)
    note("during the orbit search; nothing was written")
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode.analysis import periodic_orbits as po

    with guard.allow_large(allow_large):
        orbs = po.periodic_orbits(rbar, protocol, max_period, seeds=seeds,
                                  iterations=iterations, tol=tol, progress=progress)
    typer.echo(f"periodic orbits of period 1..{max_period}: "
               + _header(theta_z_deg, theta_x_deg, rbar, eps)
               + f", {seeds} seeds, {iterations} iterations")
    typer.echo(f"{'k':>2} {'kind':<22} {'trace':>11} {'rot.no':>7} {'residual':>9} "
               f"{'x':>10} {'y':>10} {'z':>10} layer")
    for o in orbs:
        x, y, z = o.points[0]
        rot = "-" if math.isnan(o.rotation_number) else f"{o.rotation_number:.4f}"
        typer.echo(f"{o.period:>2} {o.kind:<22} {o.trace:>11.6f} {rot:>7} "
                   f"{o.residual:>9.1e} {x:>10.6f} {y:>10.6f} {z:>10.6f} "
                   f"{int(np.sum(o.in_layer))}/{o.period}")
    counts = ", ".join(f"period {k}: {sum(o.period == k for o in orbs)}"
                       for k in range(1, max_period + 1))
    typer.echo(f"{len(orbs)} orbit(s) ({counts})")
    if json_path is not None:
        doc = dict(theta_z_deg=theta_z_deg, theta_x_deg=theta_x_deg, rbar=rbar, eps=eps,
                   max_period=max_period, seeds=seeds, iterations=iterations, tol=tol,
                   orbits=[o.to_dict() for o in orbs])
        with open(_parent(json_path), "w") as f:
            json.dump(doc, f, indent=1)
        typer.echo(f"wrote {json_path}")


@app.command("periodic-points")
def periodic_points_cmd(
    theta_z_deg: ThetaZDeg = 180.0,
    theta_x_deg: ThetaXDeg = 180.0,
    rbar: RbarOpt = 0.62,
    eps: EpsOpt = None,
    period: Annotated[list[int] | None, typer.Option(
        "--period", help="Period k >= 1 (repeat for several; default 1 and 2): orbits of "
        "period 1..max k are searched.", parser=parse_count)] = None,
    seeds: Annotated[int, Count("Seed points of the orbit search (per period).")] = 16,
    tol: Annotated[float, typer.Option(
        help="Keep orbits with |P^k(q) - q| <= tol at every point (> 0).")] = 1e-12,
    allow_large: AllowLargeOpt = False,
) -> None:
    """An alias of `orbits --max-period K` (K the largest --period): periodic orbits on a
    shell, each once, with their stability class."""
    ks = [model.check_int(k, "--period", 1) for k in (period or [1, 2])]
    typer.echo(f"periodic-points is an alias of: tumbler-ode orbits --max-period {max(ks)} "
               f"--seeds {seeds} (periods 1..{max(ks)}; the same search)")
    _orbits(theta_z_deg, theta_x_deg, rbar, eps, max(ks), seeds, 30, tol, None, True,
                   "--period/--seeds", allow_large)


# --------------------------------------------------------------------------------------
# continue
# --------------------------------------------------------------------------------------


def _user_value(parameter: str, v: float) -> float:
    """A parameter value in the user's units (degrees for the angles)."""
    return math.degrees(v) if parameter.startswith("theta") else float(v)


def _stop(parameter: str, stop, rbar: float, eps: float) -> float:
    """Check `--stop` in the user's units; return it in the library's (radians)."""
    if stop is None:
        raise CLIError("--stop is required: the value of --parameter to continue to")
    model.check_scalar(stop, "--stop")
    if parameter == "rbar":
        if not (np.isfinite(stop) and eps < stop < 1.0):
            raise CLIError(f"--stop for --parameter rbar must lie in (--eps, 1) = ({eps:g}, 1), "
                           f"got {stop!r}")
        return float(stop)
    if parameter == "eps":
        if not (np.isfinite(stop) and 0.0 < stop < rbar):
            raise CLIError(f"--stop for --parameter eps must lie in (0, --rbar) = "
                           f"(0, {rbar:g}), got {stop!r}")
        return float(stop)
    return parse_angle(stop, "--stop")


@app.command("continue")
def continue_cmd(
    theta_z_deg: ThetaZDeg = _TZ,
    theta_x_deg: ThetaXDeg = _TX,
    rbar: RbarOpt = _RBAR,
    eps: EpsOpt = None,
    parameter: Annotated[str, typer.Option(
        help="The parameter continued: rbar, eps, theta-z or theta-x (degrees).")] = "rbar",
    stop: Annotated[float | None, typer.Option(
        help="The value of --parameter to reach (degrees for theta-z/theta-x).",
        show_default=False)] = None,
    step: Annotated[float, typer.Option(
        help="Largest pseudo-arclength step, in the units of (point, parameter); radians "
             "for the angles.")] = 0.01,
    max_steps: Annotated[int, Count("Most continuation steps.", "--max-steps")] = 2000,
    period: Annotated[int, Count("Period k of the orbit.", "--period")] = 2,
    kind: KindOpt = "elliptic",
    index: IndexOpt = 0,
    point: PointOpt = None,
    seeds: SeedsOpt = 16,
    iterations: IterOpt = 30,
    tol: Annotated[float, typer.Option(
        help="Residual accepted by the orbit search (> 0).")] = 1e-12,
    csv_path: Annotated[str | None, typer.Option(
        "--csv", help="Write the branch to this .csv file (events as # lines first).")] = None,
    plot: Annotated[str | None, typer.Option(
        "--plot", help="Write the bifurcation diagram (trace vs parameter) to this .png.")
    ] = None,
) -> None:
    """Pseudo-arclength continuation of one periodic orbit in rbar, eps, theta-z or theta-x:
    the branch (parameter, trace, stability class) and its events (saddle-node at trace 2,
    period-doubling at -2, 1:3 at -1, 1:4 at 0, border collisions)."""
    protocol, eps, rbar = _protocol(theta_z_deg, theta_x_deg, eps, rbar)
    if parameter not in _PARAMS:
        raise CLIError(f"--parameter {parameter!r}: expected one of {list(_PARAMS)}")
    par = _PARAMS[parameter]
    stop_v = _stop(par, stop, rbar, eps)
    step = model.check_positive(step, "--step")
    max_steps = model.check_int(max_steps, "--max-steps", 1)
    period = model.check_int(period, "--period", 1)
    kind = _kind(kind)
    index = model.check_int(index, "--index", 0)
    q = _parse_point_opt(point)
    seeds, iterations, tol = _search_opts(seeds, iterations, tol)
    csv_path = _out_path(csv_path, "--csv", (".csv",))
    plot = _out_path(plot, "--plot", (".png",))
    start = {"rbar": rbar, "eps": eps, "theta_z": float(protocol.theta_z),
             "theta_x": float(protocol.theta_x)}[par]
    n_steps = min(max_steps, math.ceil(abs(stop_v - start) / step * 2) + 1)
    # per step: <= 12 corrector iterations, each the map of k periods with its Jacobian
    # (~5 map evaluations), plus the stability at every branch point
    cont = guard.Estimate(maps=float(n_steps * 13 * 5 * 2 * period), memory=2**20)
    est = cont if q is not None else _search_estimate(seeds, iterations, [period])
    if q is None:
        est = guard.Estimate(maps=est.maps + cont.maps, memory=est.memory, what=est.what)
    show_estimate(est, "--seeds")
    note("before the branch was finished; nothing was written")
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode.analysis import continuation as co

    o, n_match = _start_orbit(rbar, protocol, period, kind, index, q, seeds, iterations,
                              tol, " (or --kind any)")
    try:
        b = co.continue_orbit(o.points[0], rbar, protocol, period, par, stop=stop_v, step=step,
                              max_steps=max_steps)
    except ValueError as e:  # e.g. the corrector fails at the start
        raise CLIError(f"continue: {e}") from None
    unit = " deg" if par.startswith("theta") else ""
    pv = np.array([_user_value(par, v) for v in b.values])
    typer.echo(f"continuation of a period-{period} orbit in {parameter} from "
               f"{_user_value(par, start):g}{unit} to {_user_value(par, stop_v):g}{unit}: "
               + _header(theta_z_deg, theta_x_deg, rbar, eps))
    typer.echo(f"start: {o.kind} orbit (trace {o.trace:.6f}) through "
               f"({', '.join(f'{v:.6f}' for v in o.points[0])})"
               + ("" if q is not None else f", orbit {index} of {n_match} {kind} found"))
    typer.echo(f"{'i':>4} {parameter:>12} {'trace':>11} {'det-1':>9} {'residual':>9} "
               f"{'x':>10} {'y':>10} {'z':>10} kind")
    for i in range(len(b.values)):
        x, y, z = b.points[i]
        typer.echo(f"{i:>4} {pv[i]:>12.6f} {b.trace[i]:>11.6f} {b.det[i] - 1:>9.1e} "
                   f"{b.residual[i]:>9.1e} {x:>10.6f} {y:>10.6f} {z:>10.6f} {b.kind[i]}")
    typer.echo(f"{len(b.values)} branch point(s); stopped: {b.stopped}")
    typer.echo(f"events ({len(b.events)}):")
    for ev in b.events:
        tr = "-" if math.isnan(ev.trace) else f"{ev.trace:g}"
        typer.echo(f"  {ev.kind:<17} at {parameter} = {_user_value(par, ev.value):.6f}{unit}, "
                   f"trace {tr}{_jump(ev)}")
    if csv_path is not None:
        with open(_parent(csv_path), "w", newline="") as f:
            for ev in b.events:
                f.write(f"# event: {ev.kind}, {parameter} = {_user_value(par, ev.value):.10g}, "
                        f"smooth = {ev.smooth}\n")
            w = csv.writer(f)
            w.writerow([parameter, "trace", "det", "residual", "x", "y", "z", "kind"])
            for i in range(len(b.values)):
                w.writerow([f"{pv[i]:.12g}", f"{b.trace[i]:.12g}", f"{b.det[i]:.12g}",
                            f"{b.residual[i]:.3e}", *(f"{v:.12g}" for v in b.points[i]),
                            b.kind[i]])
        typer.echo(f"wrote {csv_path}")
    if plot is not None:
        _plot_branch(b, pv, par, parameter, unit, rbar, protocol, period, plot)
        typer.echo(f"wrote {plot}")


def _jump(e) -> str:
    """A trace event in an interval with a border collision may be a jump, not a crossing."""
    if e.smooth or e.kind == "border collision":
        return ""
    return " (non-smooth: a jump across a border collision, not a crossing)"


def _plot_branch(b, pv, par, parameter, unit, rbar, protocol, period, path) -> None:
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode import plotting

    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 5.6), constrained_layout=True)
    plotting.plot_branch(ax, b, pv, period, lambda v: _user_value(par, v))
    label = {"rbar": r"$\bar R$", "eps": r"$\epsilon$", "theta_z": r"$\theta_z$ (deg)",
             "theta_x": r"$\theta_x$ (deg)"}[par]
    ax.set_xlabel(label, fontsize=14)
    ax.set_ylabel(f"trace of the Jacobian of $P^{{{period}}}$", fontsize=14)
    ax.tick_params(labelsize=12)
    ax.legend(fontsize=10, loc="best", framealpha=0.9)
    ax.set_title(plotting.param_title(rbar, protocol, prefix=(
        f"Period-{period} orbit continued in {parameter}, start")), fontsize=13)
    plotting.save_figure(fig, path, formats=("png",))


# --------------------------------------------------------------------------------------
# manifolds
# --------------------------------------------------------------------------------------


@app.command("manifolds")
def manifolds_cmd(
    theta_z_deg: ThetaZDeg = _TZ,
    theta_x_deg: ThetaXDeg = _TX,
    rbar: RbarOpt = _RBAR,
    eps: EpsOpt = None,
    period: Annotated[int, Count("Period k of the hyperbolic point.", "--period")] = 1,
    index: IndexOpt = 0,
    point: PointOpt = None,
    side: Annotated[list[int] | None, typer.Option(
        "--side", help="Branch side +1 or -1 (repeat for both; default both).")] = None,
    arclength: Annotated[float, typer.Option(
        help="Length each branch is grown to (> 0).")] = 4.0,
    max_spacing: Annotated[float, typer.Option(
        help="Largest distance between consecutive manifold points (> 0).")] = 0.01,
    max_homoclinic: Annotated[int, Count(
        "Most homoclinic points reported per pair of branches (>= 0).", "--max-homoclinic")] = 3,
    seeds: SeedsOpt = 16,
    iterations: IterOpt = 30,
    tol: Annotated[float, typer.Option(
        help="Residual accepted by the orbit search (> 0).")] = 1e-12,
    npz: Annotated[str | None, typer.Option(
        "--npz", help="Write the branches and homoclinic points to this .npz file.")] = None,
    plot: Annotated[str | None, typer.Option(
        "--plot", help="Write the manifolds on the Lambert disk to this .png.")] = None,
) -> None:
    """Stable and unstable manifolds of a hyperbolic periodic point (grown by refinement in
    the curve parameter, never interpolated), and the homoclinic points where an unstable
    and a stable branch cross (refined by Newton)."""
    protocol, eps, rbar = _protocol(theta_z_deg, theta_x_deg, eps, rbar)
    period = model.check_int(period, "--period", 1)
    index = model.check_int(index, "--index", 0)
    q = _parse_point_opt(point)
    sides = sorted(set(side or [1, -1]), reverse=True)
    for s in sides:
        if s not in (1, -1):
            raise CLIError(f"--side {s}: expected +1 or -1")
    arclength = model.check_positive(arclength, "--arclength")
    max_spacing = model.check_positive(max_spacing, "--max-spacing")
    max_homoclinic = model.check_int(max_homoclinic, "--max-homoclinic", 0)
    seeds, iterations, tol = _search_opts(seeds, iterations, tol)
    npz = _out_path(npz, "--npz", (".npz",))
    plot = _out_path(plot, "--plot", (".png",))
    n_pts = arclength / max_spacing * 2.0 * 2 * len(sides)  # points of all branches (x2 refine)
    # each point: the map F^n from the fundamental domain, n <= ~12 levels of k (x2) periods
    grow = guard.Estimate(maps=float(n_pts * 12 * 2 * 2 * period),
                          memory=float(n_pts * 3 * 8 * 4 + 2**20), what="manifold points")
    est = grow if q is not None else guard.Estimate(
        maps=grow.maps + _search_estimate(seeds, iterations, [period]).maps,
        memory=max(grow.memory, _search_estimate(seeds, iterations, [period]).memory),
        what=grow.what)
    show_estimate(est, "--arclength/--max-spacing")
    note("while growing the manifolds; nothing was written")
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode.analysis import manifolds as mf

    o, n_match = _start_orbit(rbar, protocol, period, "hyperbolic", index, q, seeds,
                              iterations, tol, "")
    if o.kind not in stability.ORBIT_KINDS["hyperbolic"]:
        raise CLIError(f"--point: the period-{period} point is {o.kind} (trace "
                       f"{o.trace:.6f}), not hyperbolic: it has no stable/unstable manifolds")
    p0 = o.points[0]
    branches = {}
    for kd in ("unstable", "stable"):
        for s in sides:
            branches[kd, s] = mf.manifold(p0, rbar, protocol, period, kd, s,
                                          arclength=arclength, max_spacing=max_spacing)
    typer.echo(f"manifolds of a period-{period} {o.kind} point: "
               + _header(theta_z_deg, theta_x_deg, rbar, eps))
    typer.echo(f"point ({', '.join(f'{v:.6f}' for v in p0)}), trace {o.trace:.6f}, residual "
               f"{o.residual:.1e}" + ("" if q is not None else
                                       f", orbit {index} of {n_match} hyperbolic found"))
    typer.echo(f"{'branch':<12} {'side':>4} {'eigenvalue':>11} {'points':>7} {'length':>8} "
               f"{'spacing':>8} {'unresolved':>10}")
    for (kd, s), m in branches.items():
        sp = float(np.max(np.linalg.norm(np.diff(m.points, axis=0), axis=1))) \
            if len(m.points) > 1 else 0.0
        typer.echo(f"{kd:<12} {s:>+4d} {m.eigenvalue:>11.6f} {len(m.points):>7d} "
                   f"{m.arclength:>8.4f} {sp:>8.5f} {m.unresolved:>10d}")
    homs = []
    if max_homoclinic:
        for su in sides:
            for ss in sides:
                for h in mf.homoclinic_points(branches["unstable", su], branches["stable", ss],
                                              max_points=max_homoclinic):
                    homs.append((su, ss, h))
    typer.echo(f"homoclinic points ({len(homs)}):")
    if homs:
        typer.echo(f"  {'u':>2} {'s':>2} {'x':>10} {'y':>10} {'z':>10} {'t_u':>8} {'t_s':>8} "
                   f"{'gap':>8} {'angle':>6} {'back_u':>8} {'back_s':>8}")
    for su, ss, h in homs:
        x, y, z = h.point
        typer.echo(f"  {su:>+2d} {ss:>+2d} {x:>10.6f} {y:>10.6f} {z:>10.6f} {h.t_u:>8.4f} "
                   f"{h.t_s:>8.4f} {h.gap:>8.1e} {h.angle:>6.3f} {h.backward:>8.1e} "
                   f"{h.forward:>8.1e}")
    if npz is not None:
        arrays = {f"{kd}_{'plus' if s > 0 else 'minus'}": m.points
                  for (kd, s), m in branches.items()}
        arrays.update({f"t_{kd}_{'plus' if s > 0 else 'minus'}": m.t
                       for (kd, s), m in branches.items()})
        np.savez(_parent(npz), point=p0, trace=o.trace, period=period, rbar=rbar, eps=eps,
                 theta_z_deg=theta_z_deg, theta_x_deg=theta_x_deg,
                 homoclinic=np.array([h.point for _, _, h in homs]).reshape(-1, 3),
                 **arrays)  # type: ignore[arg-type]  # no key is allow_pickle
        typer.echo(f"wrote {npz}")
    if plot is not None:
        _plot_manifolds(branches, o, homs, rbar, eps, protocol, period, plot)
        typer.echo(f"wrote {plot}")


def _plot_manifolds(branches, o, homs, rbar, eps, protocol, period, path) -> None:
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode import plotting
    from tumbler_ode.core import shells

    plt = _plt()
    rim = float(np.sqrt(2 * rbar * (rbar + float(shells.y_c(rbar, eps)))))
    fig, ax = plt.subplots(figsize=(8.4, 8.4), constrained_layout=True)
    colors = {"unstable": "tab:red", "stable": "tab:blue"}
    seen = set()
    for (kd, _s), m in branches.items():
        pts = np.asarray(m.points)
        X, Z = plotting.lambert_projection(pts, rbar)
        bulk = np.asarray(shells.in_bulk_zone(pts, rbar, eps))
        X, Z = np.where(bulk, X, np.nan), np.where(bulk, Z, np.nan)
        ax.plot(X, Z, "-", color=colors[kd], lw=1.4,
                label=f"{kd} manifold" if kd not in seen else None)
        seen.add(kd)
    f = plotting.lambert_projection(o.points, rbar)
    ax.plot(f[0], f[1], "X", color="k", ms=13, mec="w",
            label=f"period-{period} point, trace {o.trace:.2f}")
    if homs:
        H = np.array([h.point for _, _, h in homs])
        hx, hz = plotting.lambert_projection(H, rbar)
        ax.plot(hx, hz, "*", color="magenta", ms=16, mec="k",
                label=f"homoclinic points ({len(homs)})")
    a = np.linspace(0.0, 2 * np.pi, 361)
    ax.plot(rim * np.cos(a), rim * np.sin(a), "-", color="k", lw=1.2,
            label="layer/bulk boundary (rim)")
    ax.set_aspect("equal")
    ax.set_xlim(-rim * 1.05, rim * 1.05)
    ax.set_ylim(-rim * 1.05, rim * 1.05)
    ax.set_xlabel("Lambert X (bottom pole at the centre)", fontsize=13)
    ax.set_ylabel("Lambert Z", fontsize=13)
    ax.tick_params(labelsize=11)
    ax.legend(loc="upper left", fontsize=10, framealpha=0.9)
    ax.set_title(plotting.param_title(rbar, protocol, prefix=(
        "Manifolds on the bulk zone (layer-cap parts not drawn)\n")).replace("\n: ", "\n"),
        fontsize=12)
    plotting.save_figure(fig, path, formats=("png",))
