"""Command-line interface: `tumbler-ode COMMAND ...`.

Every command validates its input and, on bad input, exits non-zero with a one-line
message (`tumbler-ode: error: ...`), never a traceback. Commands of later subsystems are
registered here from their own modules' public functions; this module holds no physics.
"""

from __future__ import annotations

import sys
from typing import Annotated

import numpy as np
import typer

try:  # typer >= 0.26 vendors click as typer._click
    from typer._click import exceptions as _click_exc
except ImportError:  # pragma: no cover - older typer uses click itself
    import click.exceptions as _click_exc

# Options shared by several commands (declared once).
ThetaZDeg = Annotated[float, typer.Option(help="Rotation angle about z, degrees.")]
ThetaXDeg = Annotated[float, typer.Option(help="Rotation angle about x, degrees.")]
RbarOpt = Annotated[float, typer.Option(help="Shell label.")]
EpsOpt = Annotated[float, typer.Option(help="Layer depth (both rotations).")]


app = typer.Typer(
    name="tumbler-ode",
    help="Continuum model of granular flow in a half-full blinking spherical tumbler.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


class CLIError(Exception):
    """An error to report to the user as one line (exit code 2)."""


def parse_point(text: str) -> tuple[float, float, float]:
    """Parse `"x,y,z"` into three floats, or raise `CLIError`."""
    parts = text.split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise CLIError(f"--point {text!r}: expected three numbers 'x,y,z'") from None
    if len(vals) != 3:
        raise CLIError(f"--point {text!r}: expected three numbers 'x,y,z', got {len(vals)}")
    return vals  # type: ignore[return-value]


@app.command()
def version() -> None:
    """Print the versions of tumbler_ode and of the numerical stack."""
    import diffrax
    import equinox
    import jax
    import jaxlib
    import optimistix

    from . import __version__

    typer.echo(f"tumbler_ode {__version__}")
    for mod in (jax, jaxlib, diffrax, equinox, optimistix, np):
        typer.echo(f"  {mod.__name__} {mod.__version__}")
    typer.echo(f"  float64 enabled: {jax.config.jax_enable_x64}")


@app.command("map")
def map_points(
    point: Annotated[
        list[str], typer.Option("--point", help="A point 'x,y,z' (repeat for several).")
    ],
    theta_z_deg: ThetaZDeg = 45.0,
    theta_x_deg: ThetaXDeg = 65.0,
    eps: EpsOpt = 0.15,
    eps_z: Annotated[float | None, typer.Option(help="Layer depth of the z-rotation.")] = None,
    eps_x: Annotated[float | None, typer.Option(help="Layer depth of the x-rotation.")] = None,
    periods: Annotated[int, typer.Option(help="Number of periods.")] = 1,
    every: Annotated[int, typer.Option(help="Print every k-th period.")] = 1,
) -> None:
    """Map points with the exact solution and print a table of their positions."""
    from . import exact

    pts = np.array([parse_point(p) for p in point], dtype=np.float64)
    ez = eps if eps_z is None else eps_z
    ex = eps if eps_x is None else eps_x
    if every < 1:
        raise CLIError(f"--every must be >= 1, got {every}")
    traj = np.asarray(
        exact.trajectory(pts, ez, ex, np.deg2rad(theta_z_deg), np.deg2rad(theta_x_deg), periods)
    )
    typer.echo(
        f"exact map: theta_z = {theta_z_deg:g} deg, theta_x = {theta_x_deg:g} deg, "
        f"eps_z = {ez:g}, eps_x = {ex:g}"
    )
    typer.echo(f"{'point':>5} {'period':>6} {'x':>20} {'y':>20} {'z':>20}")
    for i in range(len(pts)):
        for n in range(0, periods + 1):
            if n % every and n != periods:
                continue
            x, y, z = traj[n, i]
            typer.echo(f"{i:>5} {n:>6} {x:>20.15f} {y:>20.15f} {z:>20.15f}")


# --- study, study-plot (issue 5: the parametric study; owner: tumbler_ode/study.py) ---


def _parse_floats(text: str | None, name: str) -> list[float] | None:
    """Parse `"a,b,c"` into floats, or raise `CLIError`; `None` stays `None`."""
    if text is None:
        return None
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise CLIError(f"{name} {text!r}: expected comma-separated numbers") from None
    if not vals:
        raise CLIError(f"{name} {text!r}: expected at least one number")
    return vals


@app.command("study")
def study_cmd(
    store: Annotated[str, typer.Argument(help="zarr store (created, or resumed if it exists).")],
    eps: Annotated[str, typer.Option(help="Layer depths, comma-separated.")] = "0.15,0.05",
    theta_start: Annotated[float, typer.Option(help="First angle, degrees (both axes).")] = 5.0,
    theta_step: Annotated[float, typer.Option(help="Angle step, degrees.")] = 25.0,
    theta_stop: Annotated[float, typer.Option(help="Last angle, degrees (included).")] = 355.0,
    theta_z: Annotated[str | None, typer.Option(help="Explicit theta_z list, degrees.")] = None,
    theta_x: Annotated[str | None, typer.Option(help="Explicit theta_x list, degrees.")] = None,
    shells: Annotated[int, typer.Option(help="Shells per eps: Rbar from eps+0.1 to 0.95.")] = 10,
    rbar: Annotated[str | None, typer.Option(help="Explicit Rbar list (all eps).")] = None,
    periods: Annotated[int, typer.Option(help="Periods p.")] = 200,
    n_bins: Annotated[int, typer.Option("--N", help="Bins per direction.")] = 14,
    m_tracers: Annotated[int, typer.Option("--M", help="Tracers per bin and direction.")] = 10,
    method: Annotated[str, typer.Option(help="exact | diffrax | scipy (integrated).")] = "exact",
    solver: Annotated[str | None, typer.Option(help="Solver of an integrated method.")] = None,
    rtol: Annotated[float | None, typer.Option(help="rtol of an integrated method.")] = None,
    atol: Annotated[float | None, typer.Option(help="atol of an integrated method.")] = None,
    scheduler: Annotated[str, typer.Option(
        help="'local' (LocalCluster), 'none' (in process) or a scheduler address.")] = "local",
    workers: Annotated[int | None, typer.Option(help="Local workers (default: cores).")] = None,
    threads_per_worker: Annotated[int | None, typer.Option(
        help="XLA threads per local worker (default: cores / workers).")] = None,
    max_runs: Annotated[int | None, typer.Option(help="Stop after about this many runs.")] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Run (or resume) the parametric study (the paper's by default) into a zarr store."""
    from . import study

    if theta_z is None and theta_x is None:
        tz = tx = study.theta_grid(theta_start, theta_step, theta_stop)
    else:
        grid = study.theta_grid(theta_start, theta_step, theta_stop)
        tz = _parse_floats(theta_z, "--theta-z") or grid
        tx = _parse_floats(theta_x, "--theta-x") or grid
    opts = {}
    if solver is not None:
        opts["scipy_method" if method == "scipy" else "solver"] = solver
    if rtol is not None:
        opts["rtol"] = rtol
    if atol is not None:
        opts["atol"] = atol
    params = study.study_params(
        eps=_parse_floats(eps, "--eps"), theta_z_deg=tz, theta_x_deg=tx, n_shells=shells,
        rbar=_parse_floats(rbar, "--rbar"), periods=periods, N=n_bins, M=m_tracers,
        method=method, solver_opts=opts)
    study.run_study(store, params, scheduler=scheduler, n_workers=workers,
                    threads_per_worker=threads_per_worker, max_runs=max_runs,
                    progress=progress, log=typer.echo)


@app.command("study-plot")
def study_plot_cmd(
    store: Annotated[str, typer.Argument(help="A study store written by 'tumbler-ode study'.")],
    out: Annotated[str, typer.Option(help="Output directory.")] = "study_out",
    fit_periods: Annotated[int | None, typer.Option(
        help="Refit tau, bias over n = 0..FIT_PERIODS from the stored I(n).")] = None,
) -> None:
    """Figures, per-run CSV table and findings table from a study store."""
    from . import study_plots

    paths = study_plots.study_report(store, out, fit_periods)
    for p in paths:
        typer.echo(p)


# --- end study, study-plot ---


# --- mix (issue 4: mixing on invariant shells; owner: tumbler_ode/mixing.py) ---


@app.command("mix")
def mix_cmd(
    theta_z_deg: ThetaZDeg = 45.0,
    theta_x_deg: ThetaXDeg = 65.0,
    rbar: Annotated[float, typer.Option(help="Shell label Rbar, in (eps, 1).")] = 0.5,
    eps: Annotated[float, typer.Option(help="Layer depth of both rotations.")] = 0.15,
    periods: Annotated[int, typer.Option(help="Periods p of I(n).")] = 200,
    n_bins: Annotated[int, typer.Option("--N", help="Bins per direction.")] = 14,
    m_tracers: Annotated[int, typer.Option("--M", help="Tracers per bin and direction.")] = 10,
    method: Annotated[str, typer.Option(help="exact | diffrax | scipy (integrated).")] = "exact",
    solver: Annotated[str | None, typer.Option(help="Solver of an integrated method.")] = None,
    rtol: Annotated[float | None, typer.Option(help="rtol of an integrated method.")] = None,
    atol: Annotated[float | None, typer.Option(help="atol of an integrated method.")] = None,
    out: Annotated[str | None, typer.Option(
        help="Panel file stem (writes .png and .pdf); default mix_tz.._tx.._R.._eps..")] = None,
    plot: Annotated[bool, typer.Option(help="Write the combined panel.")] = True,
    pattern_periods: Annotated[int, typer.Option(help="Periods of the pattern.")] = 100,
    pattern_m: Annotated[int, typer.Option(
        "--pattern-M", help="Tracers per bin and direction of the pattern.")] = 40,
    poincare_periods: Annotated[int, typer.Option(help="Periods of the Poincare section.")] = 1000,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Intensity of segregation on one shell: print tau, bias, R^2, RMSE; write the panel."""
    from . import mixing

    for name, v in (("--periods", periods), ("--pattern-periods", pattern_periods),
                    ("--poincare-periods", poincare_periods)):
        if v < 0:
            raise CLIError(f"{name} must be >= 0, got {v}")
    if plot and (pattern_m < 1 or poincare_periods < 1):
        raise CLIError("--pattern-M and --poincare-periods must be >= 1")
    if periods < 2:
        raise CLIError(f"--periods must be >= 2 for a fit, got {periods}")
    opts = {}
    if solver is not None:
        opts["scipy_method" if method == "scipy" else "solver"] = solver
    if rtol is not None:
        opts["rtol"] = rtol
    if atol is not None:
        opts["atol"] = atol
    tz, tx = np.deg2rad(theta_z_deg), np.deg2rad(theta_x_deg)
    curve = mixing.intensity_curve(tz, tx, rbar, eps, periods=periods, N=n_bins, M=m_tracers,
                                   method=method, progress=progress, **opts)
    fit = mixing.fit_tau_bias(curve.I)
    typer.echo(
        f"mix: theta_z = {theta_z_deg:g} deg, theta_x = {theta_x_deg:g} deg, Rbar = {rbar:g}, "
        f"eps = {eps:g}, p = {periods}, N = {n_bins}, M = {m_tracers}, method = {method}"
    )
    typer.echo(f"tau    = {fit.tau:.6g}")
    typer.echo(f"bias   = {fit.bias:.6g}")
    typer.echo(f"R^2    = {fit.r2:.6g}")
    typer.echo(f"RMSE   = {fit.rmse:.6g}")
    typer.echo(f"status = {fit.status} ({fit.message})")
    lo = 100 * curve.left_out_fraction[1:].mean()
    typer.echo(f"left out (in the flowing layer): mean {lo:.2f}% of {curve.n_tracers} tracers; "
               f"I({periods}) = {curve.I[-1]:.6g}")
    if plot:
        from . import plotting

        if out is None:
            out = f"mix_tz{theta_z_deg:g}_tx{theta_x_deg:g}_R{rbar:g}_eps{eps:g}"
        if progress:
            typer.echo("drawing the panel (pattern, Poincare section, I(n)) ...", err=True)
        panel = plotting.case_panel(tz, tx, rbar, eps, curve=curve,
                                    pattern_periods=pattern_periods, pattern_M=pattern_m,
                                    poincare_periods=poincare_periods)
        for p in plotting.save_figure(panel.figure, out):
            typer.echo(f"wrote {p}")


# --- end mix ---


# --- lyapunov, periodic-points, ftle (issue 8: dynamics; owner: tumbler_ode/dynamics.py) ---


def _shell_seed_points(rbar: float, eps: float, n: int):
    """`n` points spread evenly in area over the bulk zone of shell `rbar`."""
    from . import shells

    return shells.spread_points(rbar, eps, n)


@app.command("lyapunov")
def lyapunov_cmd(
    theta_z_deg: ThetaZDeg = 305.0,
    theta_x_deg: ThetaXDeg = 55.0,
    rbar: Annotated[float, typer.Option(help="Shell label (symmetric case).")] = 0.23,
    eps: EpsOpt = 0.05,
    eps_z: Annotated[float | None, typer.Option(help="z layer depth (volume mode).")] = None,
    eps_x: Annotated[float | None, typer.Option(help="x layer depth (volume mode).")] = None,
    point: Annotated[list[str] | None, typer.Option(
        "--point", help="Start point 'x,y,z' (repeat); default: --seeds points on the shell.")
    ] = None,
    seeds: Annotated[int, typer.Option(help="Points spread over the shell's bulk zone.")] = 8,
    periods: Annotated[int, typer.Option(help="Periods averaged over.")] = 2000,
    transient: Annotated[int, typer.Option(help="Periods discarded first.")] = 0,
) -> None:
    """Lyapunov exponents per period (QR method): on the shell through each point
    (symmetric case), or the three exponents in the volume when --eps-z/--eps-x differ."""
    from . import dynamics

    ez = eps if eps_z is None else eps_z
    ex = eps if eps_x is None else eps_x
    if seeds < 1:
        raise CLIError(f"--seeds must be >= 1, got {seeds}")
    pts = (np.array([parse_point(p) for p in point]) if point
           else _shell_seed_points(rbar, ez, seeds))
    tz, tx = np.deg2rad(theta_z_deg), np.deg2rad(theta_x_deg)
    if ez == ex:
        res = dynamics.lyapunov(pts, ez, tz, tx, periods, transient)
        mode = "on shells (tangent plane)"
    else:
        res = dynamics.lyapunov_3d(pts, ez, ex, tz, tx, periods, transient)
        mode = "in the volume"
    typer.echo(f"Lyapunov exponents per period {mode}: theta_z = {theta_z_deg:g} deg, "
               f"theta_x = {theta_x_deg:g} deg, eps_z = {ez:g}, eps_x = {ex:g}, "
               f"{periods} periods after {transient}")
    k = res.exponents.shape[-1]
    head = " ".join(f"{'lambda_' + str(i + 1):>12}" for i in range(k))
    typer.echo(f"{'point':>5} {'x':>10} {'y':>10} {'z':>10} {head} {'sum':>10}")
    for i, (p, lam) in enumerate(zip(pts, res.exponents, strict=True)):
        vals = " ".join(f"{v:>12.6f}" for v in lam)
        typer.echo(f"{i:>5} {p[0]:>10.6f} {p[1]:>10.6f} {p[2]:>10.6f} {vals} "
                   f"{lam.sum():>10.2e}")
    lam1 = res.exponents[:, 0]
    typer.echo(f"largest exponent: mean {lam1.mean():.6f}, min {lam1.min():.6f}, "
               f"max {lam1.max():.6f}")


@app.command("periodic-points")
def periodic_points_cmd(
    theta_z_deg: ThetaZDeg = 180.0,
    theta_x_deg: ThetaXDeg = 180.0,
    rbar: RbarOpt = 0.62,
    eps: EpsOpt = 0.15,
    period: Annotated[list[int] | None, typer.Option(
        "--period", help="Period k (repeat for several; default 1 and 2).")] = None,
    seeds: Annotated[int, typer.Option(help="Newton seeds per direction of the chart.")] = 24,
    tol: Annotated[float, typer.Option(help="Keep points with |P^k(p) - p| below this.")] = 1e-10,
) -> None:
    """Period-k points on a shell (Newton from a grid of seeds), with residuals and their
    class (elliptic / hyperbolic / parabolic from the trace of the 2x2 Jacobian)."""
    from . import dynamics

    typer.echo(f"periodic points: theta_z = {theta_z_deg:g} deg, theta_x = {theta_x_deg:g} deg, "
               f"Rbar = {rbar:g}, eps = {eps:g}")
    typer.echo(f"{'k':>2} {'x':>10} {'y':>10} {'z':>10} {'phi':>9} {'residual':>9} "
               f"{'trace':>10} {'det-1':>9} {'rot.no':>7} kind")
    for k in period or [1, 2]:
        pp = dynamics.periodic_points(rbar, eps, np.deg2rad(theta_z_deg),
                                      np.deg2rad(theta_x_deg), k, seeds, tol)
        for i in range(len(pp.points)):
            x, y, z = pp.points[i]
            typer.echo(f"{k:>2} {x:>10.6f} {y:>10.6f} {z:>10.6f} {pp.phi_y[i, 0]:>9.5f} "
                       f"{pp.residual[i]:>9.1e} {pp.trace[i]:>10.5f} {pp.det[i] - 1:>9.1e} "
                       f"{pp.rotation[i]:>7.4f} {pp.kind[i]}")
        typer.echo(f"   period {k}: {len(pp.points)} orbit(s) from {pp.n_seeds} seeds "
                   f"({pp.n_converged} converged)")


@app.command("ftle")
def ftle_cmd(
    theta_z_deg: ThetaZDeg = 180.0,
    theta_x_deg: ThetaXDeg = 180.0,
    rbar: RbarOpt = 0.62,
    eps: EpsOpt = 0.15,
    periods: Annotated[int, typer.Option(help="Number of periods n.")] = 200,
    n_phi: Annotated[int, typer.Option(help="Grid cells in longitude.")] = 120,
    n_y: Annotated[int, typer.Option(help="Grid cells in height.")] = 60,
    out: Annotated[str | None, typer.Option(help="Write the field to this .npz file.")] = None,
    figure: Annotated[str | None, typer.Option(help="Write a PNG map of the field here.")] = None,
) -> None:
    """FTLE field after n periods on a shell's bulk zone (equal-area grid), with the
    regular (unmixed) area fraction it implies."""
    from . import dynamics

    if out is not None and not out.endswith(".npz"):
        raise CLIError(f"--out {out!r}: expected a .npz path")
    rf = dynamics.regular_fraction(rbar, eps, np.deg2rad(theta_z_deg), np.deg2rad(theta_x_deg),
                                   periods, n_phi=n_phi, n_y=n_y)
    f = rf.field.ftle
    typer.echo(f"FTLE after {periods} periods: theta_z = {theta_z_deg:g} deg, "
               f"theta_x = {theta_x_deg:g} deg, Rbar = {rbar:g}, eps = {eps:g}, "
               f"{f.size} grid points")
    q = np.percentile(f, [5, 25, 50, 75, 95])
    typer.echo("  percentiles 5/25/50/75/95: " + " ".join(f"{v:.4f}" for v in q))
    typer.echo(f"  mean {f.mean():.4f}; regular fraction (FTLE < {rf.threshold:.4f}): "
               f"{rf.regular:.4f}")
    if out is not None:
        np.savez(out, phi=rf.field.phi, y=rf.field.y, ftle=f, threshold=rf.threshold)
        typer.echo(f"  wrote {out}")
    if figure is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 3.2), constrained_layout=True)
        im = ax.pcolormesh(rf.field.phi, rf.field.y, f, shading="nearest", cmap="magma")
        fig.colorbar(im, ax=ax, label="FTLE per period")
        ax.set_xlabel(r"$\varphi$ = atan2(x, z)")
        ax.set_ylabel("y")
        fig.savefig(figure, dpi=150)
        plt.close(fig)
        typer.echo(f"  wrote {figure}")


# --- end lyapunov, periodic-points, ftle ---


# --- run (issue 7: scenes; owner: tumbler_ode/scenes.py) ---


@app.command("run")
def run_cmd(
    scene: Annotated[str, typer.Argument(help="A scene file (TOML), e.g. scenes/fig2b.toml.")],
    out: Annotated[str, typer.Option(help="Output folder: the scene writes OUT/<name>/.")] = "out",
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the plan, compute nothing.")
                       ] = False,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="Override a key, 'table.key=value' (repeatable).")] = None,
) -> None:
    """Validate a scene, plan it, and compute only the outputs it asks for."""
    from . import scenes

    sc = scenes.load_scene(scene, set_ or ())
    typer.echo(scenes.format_plan(sc, scenes.plan_scene(sc)))
    if dry_run:
        return
    try:
        res = scenes.run_scene(sc, out, log=typer.echo)
    except RuntimeError as e:
        raise CLIError(f"{sc.source}: run failed (no output written): {e}") from None
    typer.echo(f"wrote {res.directory}/ ({', '.join(res.files)}) in "
               f"{res.manifest['timings']['total_s']:.1f} s")


# --- end run ---


# --- compare (issue 3: integrated vs exact; owner: tumbler_ode/compare.py) ---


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
    dt: Annotated[float | None, typer.Option(help="Fixed step (diffrax only).")] = None,
    events: Annotated[bool, typer.Option(help="Locate the layer crossings.")] = True,
    eps: EpsOpt = 0.15,
    eps_z: Annotated[float | None, typer.Option(help="Layer depth of the z-rotation.")] = None,
    eps_x: Annotated[float | None, typer.Option(help="Layer depth of the x-rotation.")] = None,
    theta_z_deg: ThetaZDeg = 45.0,
    theta_x_deg: ThetaXDeg = 65.0,
    periods: Annotated[int, typer.Option(help="Number of periods.")] = 1,
    points: Annotated[int, typer.Option(help="Number of random points.")] = 256,
    scipy_points: Annotated[
        int, typer.Option(help="Points for scipy methods (a subsample: scipy loops in Python).")
    ] = 32,
    seed: Annotated[int, typer.Option(help="Random seed of the points.")] = 0,
) -> None:
    """Integrate random points with diffrax or scipy and print errors against the exact map
    (per rotation and per period), crossing mismatches and cost (nfev, steps, wall time per
    trajectory, compile time apart)."""
    from . import compare, integrate, reference

    solvers = solver or ["tsit5"]
    rtols = rtol or [1e-8]
    for s in solvers:
        if s not in integrate.SOLVERS and s not in reference.METHODS:
            raise CLIError(f"--solver {s!r}: expected one of "
                           f"{integrate.SOLVERS + reference.METHODS}")
    if points < 1 or scipy_points < 1:
        raise CLIError("--points and --scipy-points must be >= 1")
    if periods < 1:
        raise CLIError(f"--periods must be >= 1, got {periods}")
    ez = eps if eps_z is None else eps_z
    ex = eps if eps_x is None else eps_x
    pts = compare.random_points(points, seed)
    for s in solvers:
        backend = "scipy" if s in reference.METHODS else "diffrax"
        p = pts[: min(points, scipy_points)] if backend == "scipy" else pts
        for rt in ([None] if (dt is not None and backend == "diffrax") else rtols):
            r = 1e-8 if rt is None else rt
            c = compare.compare(
                p, ez, ex, np.deg2rad(theta_z_deg), np.deg2rad(theta_x_deg), periods,
                backend=backend, solver=s, rtol=r, atol=r * atol_factor, events=events,
                dt=dt if backend == "diffrax" else None,
            )
            typer.echo(compare.format_table(c) + ("" if dt is None else f"  (dt = {dt:g})"))
            typer.echo("")


# --- end compare ---


# --- validate (issue 6: the validation suite; owner: tumbler_ode/validate.py) ---


@app.command("validate")
def validate_cmd(
    quick: Annotated[bool, typer.Option("--quick", help="CI mode (default): minutes.")] = False,
    full: Annotated[bool, typer.Option("--full", help="Full mode: the committed report.")] = False,
    out: Annotated[str, typer.Option(help="Report folder.")] = "validation_report",
    only: Annotated[str | None, typer.Option(
        help="Comma-separated scripts (work_precision, convergence, hard_cases, chaos, "
             "paper).")] = None,
    external: Annotated[bool, typer.Option(
        help="Include the other subsystems' benchmark/figure scripts.")] = True,
    resume: Annotated[bool, typer.Option(
        help="Reuse the scripts' results saved in --out by an earlier run.")] = False,
) -> None:
    """Run every validation script; write report.md, PNG figures and results.json to --out."""
    from . import validate

    if quick and full:
        raise CLIError("give --quick or --full, not both")
    names = [n.strip() for n in only.split(",") if n.strip()] if only else None
    res = validate.run_validation("full" if full else "quick", out, only=names,
                                  external=external, resume=resume, log=typer.echo)
    typer.echo(f"report: {res['report']} ({res['wall_s']:.0f} s)")
    for k in res["known"]:
        typer.echo(f"known limitation: {k}")
    if res["failed"]:
        raise CLIError(f"{len(res['failed'])} validation check(s) failed: "
                       + "; ".join(res["failed"][:5]))


# --- end validate ---


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `tumbler-ode` console script; returns the exit code."""
    try:
        app(args=argv, standalone_mode=False)
    except (CLIError, ValueError) as e:
        typer.echo(f"tumbler-ode: error: {e}", err=True)
        return 2
    except (KeyboardInterrupt, typer.Abort):
        typer.echo("tumbler-ode: interrupted", err=True)
        return 130
    except typer.Exit as e:
        return e.exit_code
    except _click_exc.ClickException as e:
        msg = e.format_message().replace("\n", " ").strip()
        if msg:  # (a bare `tumbler-ode` prints the help, no error line)
            typer.echo(f"tumbler-ode: error: {msg}", err=True)
        return e.exit_code
    return 0


def _console() -> None:  # pragma: no cover
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
