"""`compare`: integrated against exact."""

from __future__ import annotations

from typing import Annotated

import typer
import typer.main

from tumbler_ode import guard
from tumbler_ode.cli._common import (  # noqa: F401
    AllowLargeOpt,
    CLIError,
    Count,
    EpsOpt,
    EpsXOpt,
    EpsZOpt,
    Protocol,  # imported on first use
    ThetaXDeg,
    ThetaZDeg,
    app,
    model,  # imported on first use
    parse_angle,
    parse_depths,
    show_estimate,
)


@app.command("compare")
def compare_cmd(
    solver: Annotated[
        list[str] | None,
        typer.Option(help="Integrator (repeat for several): a diffrax solver (tsit5, dopri5, "
                     "dopri8, kvaerno5, bosh3, euler, heun, midpoint, ralston) or a scipy "
                     "method (RK45, DOP853, Radau, LSODA)."),
    ] = None,
    rtol: Annotated[list[float] | None, typer.Option(help="Relative tolerance (repeat).")] = None,
    atol_factor: Annotated[float, typer.Option(help="atol = rtol * this.")] = 1e-2,
    dt: Annotated[float | None, typer.Option(
        help="Fixed step (diffrax solvers only; refused with a scipy method).")] = None,
    events: Annotated[bool, typer.Option(help="Locate the layer crossings.")] = True,
    eps: EpsOpt = None,
    eps_z: EpsZOpt = None,
    eps_x: EpsXOpt = None,
    theta_z_deg: ThetaZDeg = 45.0,
    theta_x_deg: ThetaXDeg = 65.0,
    periods: Annotated[int, Count("Number of periods.")] = 1,
    points: Annotated[int, Count("Number of random points.")] = 256,
    scipy_points: Annotated[int, Count(
        "Points for scipy methods (a subsample: scipy loops in Python).")] = 32,
    seed: Annotated[int, Count("Random seed of the points.")] = 0,
    allow_large: AllowLargeOpt = False,
) -> None:
    """Integrate random points with diffrax or scipy and print errors against the exact map
    (per rotation and per period), crossing mismatches and cost (nfev, steps, wall time per
    trajectory, compile time apart)."""
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode.analysis import compare
    from tumbler_ode.integrators import diffrax_ivp as integrate
    from tumbler_ode.integrators import scipy_ivp as reference

    solvers = solver or ["tsit5"]
    rtols = [model.check_positive(r, "--rtol") for r in (rtol or [1e-8])]
    atol_factor = model.check_positive(atol_factor, "--atol-factor")
    if dt is not None:
        dt = model.check_positive(dt, "--dt")
    for s in solvers:
        if s not in integrate.SOLVERS and s not in reference.METHODS:
            raise CLIError(f"--solver {s!r}: expected one of "
                           f"{integrate.SOLVERS + reference.METHODS}")
        if dt is not None and s in reference.METHODS:
            raise CLIError(f"--dt is a fixed step of the diffrax solvers; --solver {s} "
                           "(scipy) is adaptive and takes --rtol, not --dt")
        if not events and s in reference.METHODS:
            raise CLIError("--no-events: the scipy baseline always locates the crossings")
    if dt is not None and rtol:
        raise CLIError("--rtol with --dt: a fixed step ignores the tolerance; give one "
                       "of them")
    points = model.check_int(points, "--points", 1)
    scipy_points = model.check_int(scipy_points, "--scipy-points", 1)
    periods = model.check_periods(periods, 1, "--periods")
    seed = model.check_int(seed, "--seed", 0)
    ez, ex = parse_depths(eps, eps_z, eps_x)
    tz, tx = parse_angle(theta_z_deg, "--theta-z-deg"), parse_angle(theta_x_deg, "--theta-x-deg")
    n_sc = sum(s in reference.METHODS for s in solvers) * min(points, scipy_points)
    n_dx = sum(s not in reference.METHODS for s in solvers) * points
    n_rt = 1 if dt is not None else len(rtols)
    est_sc = guard.Estimate(maps=2.0 * periods * n_sc * n_rt, memory=0, method="scipy")
    est_dx = guard.Estimate(maps=2.0 * periods * n_dx * n_rt, memory=0, method="diffrax")
    show_estimate(guard.Estimate(maps=est_sc.maps + est_dx.maps,
                                  memory=(n_sc + n_dx) * (2.0 * periods * 8 * 4 + 24 * 16),
                                  method="diffrax" if n_dx else "scipy",
                                  extra_s=est_sc.seconds if n_dx else 0.0),
                   "--points/--periods", allow_large)
    pts = compare.random_points(points, seed)
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode.methods import integrator_for_solver

    protocol = Protocol(ez, ex, tz, tx)
    for s in solvers:
        is_scipy = s in reference.METHODS
        p = pts[: min(points, scipy_points)] if is_scipy else pts
        for rt in ([None] if (dt is not None and not is_scipy) else rtols):
            r = 1e-8 if rt is None else rt
            m = integrator_for_solver(s, r, r * atol_factor, events=events,
                                      dt=None if is_scipy else dt)
            if is_scipy and not events:
                raise CLIError("--no-events: the scipy baseline always locates the crossings")
            with guard.allow_large(allow_large):
                c = guard.interruptible(compare.compare, p, protocol, periods, method=m)
            typer.echo(compare.format_table(c) + ("" if dt is None else f"  (dt = {dt:g})"))
            typer.echo("")
