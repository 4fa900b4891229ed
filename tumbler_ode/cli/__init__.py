"""Command-line interface: `tumbler-ode COMMAND ...`.

Every command validates all its options first (the shared validators `model.check_*`,
messages naming the option as typed, in the user's units), checks its output paths
(`guard.check_output`) and prints the cost of the work (`guard.Estimate`) before it computes
anything. Exit codes:

- 0: done;
- 2: bad input, an unusable output path, work refused because it would not fit in memory,
  failed validation checks, or any other error reported as one line (`tumbler-ode: error:
  ...`), never a traceback;
- 130 / 143: interrupted by SIGINT (Ctrl-C) / SIGTERM, with one line saying what was kept
  (`tumbler-ode: interrupted (SIGTERM) after 3 of 16 runs; rerun the same command to
  resume`); finished work is never lost.

Long commands show a tqdm progress bar on stderr when stderr is a terminal (off with
`--no-progress`). Commands of later subsystems are registered here from their own modules'
public functions; this module holds no physics.
"""

from __future__ import annotations

import errno
import os
import sys
from typing import Annotated

import numpy as np
import typer
import typer.main

from tumbler_ode import guard
from tumbler_ode.core import model
from tumbler_ode.core.protocol import Protocol

try:  # typer >= 0.26 vendors click as typer._click
    from typer._click import exceptions as _click_exc
except ImportError:  # pragma: no cover - older typer uses click itself
    import click.exceptions as _click_exc


class CLIError(Exception):
    """An error to report to the user as one line (exit code 2)."""


def _count(text) -> int:
    """Parse a count option: a whole number, also written like `1e6` (`1.5` is refused)."""
    if isinstance(text, int) and not isinstance(text, bool):
        return text
    try:
        f = float(str(text).strip())
    except ValueError:
        raise typer.BadParameter(f"expected a whole number, got {text!r}") from None
    if not (np.isfinite(f) and f.is_integer()):
        raise typer.BadParameter(f"expected a whole number, got {text!r}")
    return int(f)


# Options shared by several commands (declared once).
ThetaZDeg = Annotated[float, typer.Option(help="Rotation angle about z, degrees (>= 0).")]
ThetaXDeg = Annotated[float, typer.Option(help="Rotation angle about x, degrees (>= 0).")]
RbarOpt = Annotated[float, typer.Option(help="Shell label, in (eps, 1).")]
EpsOpt = Annotated[float | None, typer.Option(
    help="Layer depth of both rotations [default: 0.15].", show_default=False)]
EpsZOpt = Annotated[float | None, typer.Option(
    help="Layer depth of the z-rotation (instead of --eps).")]
EpsXOpt = Annotated[float | None, typer.Option(
    help="Layer depth of the x-rotation (instead of --eps).")]
ProgressOpt = Annotated[bool, typer.Option(
    help="Show a progress bar on stderr (only when stderr is a terminal).")]


def Count(help: str, *names: str):  # noqa: N802 - an option type
    """An integer option that also accepts `1e6`-style whole numbers."""
    return Annotated[int, typer.Option(*names, help=help, parser=_count)]


#: The layer depth when none is given.
DEFAULT_EPS = 0.15

app = typer.Typer(
    name="tumbler-ode",
    help="Continuum model of granular flow in a half-full blinking spherical tumbler.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

#: What a command has done so far, for the line printed on an interrupt.
_NOTE = {"text": ""}


def _note(text: str) -> None:
    _NOTE["text"] = text


def _err(line: str) -> None:
    typer.echo(line, err=True)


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


def _points(texts, name="--point") -> np.ndarray:
    pts = np.array([parse_point(p) for p in texts], dtype=np.float64).reshape(-1, 3)
    model.check_points(pts, name=name)
    return pts


def _depths(eps, eps_z, eps_x) -> tuple[float, float]:
    """`(eps_z, eps_x)` from `--eps` or `--eps-z`/`--eps-x` (not both), each checked."""
    if eps is not None and (eps_z is not None or eps_x is not None):
        both = "/".join(n for n, v in (("--eps-z", eps_z), ("--eps-x", eps_x)) if v is not None)
        raise CLIError(f"give either --eps (both rotations) or --eps-z and --eps-x, not --eps "
                       f"with {both}")
    e = DEFAULT_EPS if eps is None else eps
    model.check_eps(e, "--eps")
    ez = e if eps_z is None else eps_z
    ex = e if eps_x is None else eps_x
    model.check_eps(ez, "--eps-z" if eps_z is not None else "--eps")
    model.check_eps(ex, "--eps-x" if eps_x is not None else "--eps")
    return float(ez), float(ex)


def _eps(eps) -> float:
    e = DEFAULT_EPS if eps is None else eps
    model.check_eps(e, "--eps")
    return float(e)


def _angle(deg: float, name: str) -> float:
    """Check an angle option given in degrees; return it in radians."""
    model.check_theta(deg, name, unit="deg")
    return float(np.deg2rad(deg))


def _rbar(rbar: float, eps: float, eps_name: str = "--eps") -> float:
    model.check_scalar(rbar, "--rbar")
    if not (np.isfinite(rbar) and eps < rbar < 1.0):
        raise CLIError(f"--rbar must lie in ({eps_name}, 1) = ({eps:g}, 1), got {rbar!r}")
    return float(rbar)


def _solver_opts(method, solver, rtol, atol, methods=("exact", "diffrax", "scipy")) -> dict:
    """The method's options from `--solver`, `--rtol`, `--atol` (the registry's mapping)."""
    from tumbler_ode.integrators.methods import Exact, method_from_name, method_options

    if method not in methods:
        raise CLIError(f"--method {method!r}: expected one of {list(methods)}")
    for name, v in (("--rtol", rtol), ("--atol", atol)):
        if v is not None:
            model.check_positive(v, name)
    if isinstance(method_from_name(method), Exact) and (solver, rtol, atol) != (None,) * 3:
        raise CLIError("--solver, --rtol and --atol are options of an integrated --method "
                       "(diffrax or scipy), not of 'exact'")
    try:
        opts = method_options(method, solver=solver, rtol=rtol, atol=atol)
        method_from_name(method, **opts)
    except ValueError as e:
        raise CLIError(f"--method {method} --solver/--rtol/--atol: {e}") from None
    return opts


def _show_estimate(est: guard.Estimate, option: str = "", **refuse) -> guard.Estimate:
    """Print the estimate (stderr), then refuse the work if it does not fit."""
    _err(est.text())
    return est.refuse_if_too_big(option, **refuse)


@app.command()
def version() -> None:
    """Print the versions of tumbler_ode and of the numerical stack."""
    import diffrax
    import equinox
    import jax
    import jaxlib
    import optimistix

    from tumbler_ode import __version__

    typer.echo(f"tumbler_ode {__version__}")
    for mod in (jax, jaxlib, diffrax, equinox, optimistix, np):
        typer.echo(f"  {mod.__name__} {mod.__version__}")
    typer.echo(f"  float64 enabled: {jax.config.jax_enable_x64}")


#: `map` computes in blocks whose trajectory buffer stays below this many bytes.
MAP_BLOCK_BYTES = 64 * 2**20
#: Seconds per period of `map`'s scan whatever the number of points (measured, one point).
MAP_PERIOD_S = 2.5e-6


@app.command("map")
def map_points(
    point: Annotated[
        list[str], typer.Option("--point", help="A point 'x,y,z' (repeat for several).")
    ],
    theta_z_deg: ThetaZDeg = 45.0,
    theta_x_deg: ThetaXDeg = 65.0,
    eps: EpsOpt = None,
    eps_z: EpsZOpt = None,
    eps_x: EpsXOpt = None,
    periods: Count("Number of periods.") = 1,
    every: Count("Print every k-th period (and the last).") = 1,
    progress: ProgressOpt = True,
) -> None:
    """Map points with the exact solution and print a table of their positions
    (computed in blocks: memory stays small whatever --periods)."""
    pts = _points(point)
    ez, ex = _depths(eps, eps_z, eps_x)
    tz, tx = _angle(theta_z_deg, "--theta-z-deg"), _angle(theta_x_deg, "--theta-x-deg")
    periods = model.check_periods(periods, 0, "--periods")
    every = model.check_int(every, "--every", 1)
    n = len(pts)
    block = int(max(1, min(periods, MAP_BLOCK_BYTES // (24 * n))))
    rows = n * (periods // every + 1 + (periods % every != 0))
    # time: the batched rate, plus the scan's cost per period (2.5 us, measured: 1e7 periods
    # of one point in 25 s) and per printed row (~3 us)
    _show_estimate(guard.Estimate(maps=2.0 * periods * n, memory=2 * (block + 1) * n * 24,
                                  extra_s=rows * 3e-6 + periods * MAP_PERIOD_S,
                                  what=f"blocks of {block} periods"), "--periods")
    from tumbler_ode.core import exact

    protocol = Protocol(ez, ex, tz, tx)
    typer.echo(
        f"exact map: theta_z = {theta_z_deg:g} deg, theta_x = {theta_x_deg:g} deg, "
        f"eps_z = {ez:g}, eps_x = {ex:g}"
    )
    typer.echo(f"{'point':>5} {'period':>6} {'x':>20} {'y':>20} {'z':>20}")
    bar = None
    if guard.progress_enabled(progress) and periods > block:
        from tqdm.auto import tqdm

        bar = tqdm(total=periods, unit="period", desc="map", leave=False)
    try:
        cur = pts
        start = 0
        by_point: list[list[str]] = [[] for _ in range(n)]
        lines_of = (lambda i, k, p: f"{i:>5} {k:>6} {p[0]:>20.15f} {p[1]:>20.15f} "
                    f"{p[2]:>20.15f}")
        single = periods <= block  # one block: the table keeps its point-major order
        while True:
            k = min(block, periods - start)
            traj = np.asarray(exact.trajectory(cur, protocol, k)) if k else cur[None]
            for j in range(0 if start == 0 else 1, k + 1):
                nn = start + j
                if nn % every and nn != periods:
                    continue
                for i in range(n):
                    line = lines_of(i, nn, traj[j, i])
                    if single:
                        by_point[i].append(line)
                    else:
                        typer.echo(line)
            start += k
            cur = traj[-1]
            if bar is not None:
                bar.update(k)
            _note(f"after {start} of {periods} periods (the rows printed are complete)")
            if start >= periods:
                break
        if single:
            for rows_i in by_point:
                for line in rows_i:
                    typer.echo(line)
    finally:
        if bar is not None:
            bar.close()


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
    shells: Count("Shells per eps: Rbar from eps+0.1 to 0.95.") = 10,
    rbar: Annotated[str | None, typer.Option(help="Explicit Rbar list (all eps).")] = None,
    periods: Count("Periods p (>= 2: the fit needs 3 samples).") = 200,
    n_bins: Count("Bins per direction.", "--N") = 14,
    m_tracers: Count("Tracers per bin and direction.", "--M") = 10,
    method: Annotated[str, typer.Option(help="exact | diffrax | scipy (integrated).")] = "exact",
    solver: Annotated[str | None, typer.Option(help="Solver of an integrated method.")] = None,
    rtol: Annotated[float | None, typer.Option(help="rtol of an integrated method.")] = None,
    atol: Annotated[float | None, typer.Option(help="atol of an integrated method.")] = None,
    scheduler: Annotated[str, typer.Option(
        help="'local' (LocalCluster on 127.0.0.1), 'none' (in process) or a scheduler "
             "address (tcp://... or tls://..., see docs/STUDY.md).")] = "local",
    workers: Annotated[int | None, typer.Option(
        help="Local workers (default: cores).", parser=_count)] = None,
    threads_per_worker: Annotated[int | None, typer.Option(
        "--threads", "--threads-per-worker",
        help="XLA threads per local worker (default: cores / workers).", parser=_count)] = None,
    memory_limit: Annotated[str, typer.Option(
        help="Memory limit of each local worker ('1.5GiB', 'auto' = memory / workers).")
    ] = "1.5GiB",
    dashboard_address: Annotated[str, typer.Option(
        help="Where the local dashboard listens: 127.0.0.1:0 (this machine only, any port); "
             "'0.0.0.0:8787' exposes it to the network (no authentication: see "
             "docs/STUDY.md); 'none': no dashboard.")] = "127.0.0.1:0",
    max_runs: Annotated[int | None, typer.Option(
        help="Stop after about this many runs.", parser=_count)] = None,
    dry_run: Annotated[bool, typer.Option(
        "--dry-run", help="Print the plan and the estimate; compute and create nothing.")
    ] = False,
    extend: Annotated[bool, typer.Option(
        "--extend", help="Extend an existing store to new eps, angles or shells (same "
        "periods, N, M, method); finished runs are kept, not recomputed.")] = False,
    progress: ProgressOpt = True,
) -> None:
    """Run (or resume) the parametric study (the paper's by default) into a zarr store."""
    from tumbler_ode.study import run as study

    eps_l = _parse_floats(eps, "--eps")
    for e in eps_l:
        model.check_eps(e, "--eps")
    for name, v in (("--theta-start", theta_start), ("--theta-stop", theta_stop)):
        model.check_theta(v, name, unit="deg")
    if not (np.isfinite(theta_step) and theta_step > 0):
        raise CLIError(f"--theta-step must be a finite number > 0 (degrees), got {theta_step!r}")
    if theta_stop < theta_start:
        raise CLIError(f"--theta-stop ({theta_stop:g}) must be >= --theta-start "
                       f"({theta_start:g}) (degrees)")
    grid = study.theta_grid(theta_start, theta_step, theta_stop)
    tz = _parse_floats(theta_z, "--theta-z") or grid
    tx = _parse_floats(theta_x, "--theta-x") or grid
    for name, vals in (("--theta-z", tz), ("--theta-x", tx)):
        for v in vals:
            model.check_theta(v, name, unit="deg")
    rb = _parse_floats(rbar, "--rbar")
    shells = model.check_int(shells, "--shells", 1)
    periods = model.check_periods(periods, 2, "--periods")
    n_bins = model.check_int(n_bins, "--N", 1)
    m_tracers = model.check_int(m_tracers, "--M", 1)
    opts = _solver_opts(method, solver, rtol, atol)
    if workers is not None:
        workers = model.check_int(workers, "--workers", 1)
    if threads_per_worker is not None:
        threads_per_worker = model.check_int(threads_per_worker, "--threads", 1)
    if max_runs is not None:
        max_runs = model.check_int(max_runs, "--max-runs", 0)
    try:
        study._memory_limit_bytes(memory_limit)
    except ValueError as e:
        raise CLIError(f"--memory-limit {memory_limit!r}: {e}") from None
    dash = None if dashboard_address.strip().lower() in ("none", "") else dashboard_address
    params = study.study_params(
        eps=eps_l, theta_z_deg=tz, theta_x_deg=tx, n_shells=shells, rbar=rb, periods=periods,
        N=n_bins, M=m_tracers, method=method, solver_opts=opts)
    guard.check_output(store, "dir", option="STORE")
    if dry_run:
        typer.echo(study.plan_study(store, params, workers, scheduler))
        return
    _note("before the first run; rerun the same command")
    study.run_study(store, params, scheduler=scheduler, n_workers=workers,
                    threads_per_worker=threads_per_worker, max_runs=max_runs,
                    progress=guard.progress_enabled(progress), log=typer.echo, warn=_err,
                    memory_limit=memory_limit, dashboard_address=dash, extend=extend)


@app.command("study-plot")
def study_plot_cmd(
    store: Annotated[str, typer.Argument(help="A study store written by 'tumbler-ode study'.")],
    out: Annotated[str, typer.Option(help="Output directory.")] = "study_out",
    fit_periods: Annotated[int | None, typer.Option(
        help="Refit tau, bias over n = 0..FIT_PERIODS from the stored I(n).", parser=_count)
    ] = None,
) -> None:
    """Figures, per-run CSV table and findings table from a study store."""
    from tumbler_ode.study import plots as study_plots

    if fit_periods is not None:
        fit_periods = model.check_periods(fit_periods, 2, "--fit-periods")
    guard.check_output(out, "dir")
    _note("(the files written so far may be incomplete; rerun the same command)")
    paths = study_plots.study_report(store, out, fit_periods, option="--fit-periods")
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
    periods: Count("Periods p of I(n) (>= 2: the fit needs 3 samples).") = 200,
    n_bins: Count("Bins per direction.", "--N") = 14,
    m_tracers: Count("Tracers per bin and direction.", "--M") = 10,
    method: Annotated[str, typer.Option(help="exact | diffrax | scipy (integrated).")] = "exact",
    solver: Annotated[str | None, typer.Option(help="Solver of an integrated method.")] = None,
    rtol: Annotated[float | None, typer.Option(help="rtol of an integrated method.")] = None,
    atol: Annotated[float | None, typer.Option(help="atol of an integrated method.")] = None,
    out: Annotated[str | None, typer.Option(
        help="Panel file stem (writes .png and .pdf); default mix_tz.._tx.._R.._eps..")] = None,
    plot: Annotated[bool, typer.Option(help="Write the combined panel.")] = True,
    pattern_periods: Count("Periods of the pattern.") = 100,
    pattern_m: Count("Tracers per bin and direction of the pattern.", "--pattern-M") = 40,
    poincare_periods: Count("Periods of the Poincare section.") = 1000,
    curve_csv: Annotated[str | None, typer.Option(
        "--curve", help="Also write I(n) and the left-out count to this CSV file "
        "(n,I,left_out; full float64 precision).")] = None,
    progress: ProgressOpt = True,
) -> None:
    """Intensity of segregation on one shell: print tau, bias, R^2, RMSE; write the panel."""
    _angle(theta_z_deg, "--theta-z-deg"), _angle(theta_x_deg, "--theta-x-deg")
    eps = _eps(eps)
    rbar = _rbar(rbar, eps)
    periods = model.check_periods(periods, 2, "--periods")
    n_bins = model.check_int(n_bins, "--N", 1)
    m_tracers = model.check_int(m_tracers, "--M", 1)
    opts = _solver_opts(method, solver, rtol, atol)
    pattern_periods = model.check_periods(pattern_periods, 0, "--pattern-periods")
    pattern_m = model.check_int(pattern_m, "--pattern-M", 1)
    poincare_periods = model.check_periods(poincare_periods, 1, "--poincare-periods")
    if curve_csv is not None:
        guard.check_output(curve_csv, "file", option="--curve")
    if plot:
        if out is None:
            out = f"mix_tz{theta_z_deg:g}_tx{theta_x_deg:g}_R{rbar:g}_eps{eps:g}"
        for suffix in ("png", "pdf"):
            guard.check_output(f"{out}.{suffix}", "file")
    show = guard.progress_enabled(progress)
    tracers = n_bins**2 * m_tracers**2
    maps = 2.0 * periods * tracers
    mem = tracers * 24 * 8 + (periods + 1) * (80 if opts or show else 16)
    if plot:
        p_tr = n_bins**2 * pattern_m**2
        maps += 2.0 * pattern_periods * p_tr + 2.0 * poincare_periods * 16
        mem = max(mem, p_tr * 24 * 8 + (poincare_periods + 1) * 16 * 24)
    _show_estimate(guard.Estimate(maps=maps, memory=mem, method=method,
                                  what=f"{tracers} tracers, I(n) for n = 0..{periods}"),
                   "--periods")
    from tumbler_ode.analysis import mixing

    _note("before I(n) was complete; nothing was written")
    from tumbler_ode.integrators.methods import method_from_name

    protocol = Protocol.symmetric_deg(eps, theta_z_deg, theta_x_deg)
    curve = mixing.intensity_curve(rbar, protocol, periods, N=n_bins, M=m_tracers,
                                   method=method_from_name(method, **opts), progress=show)
    fit = mixing.fit_tau_bias(curve.I)
    if curve_csv is not None:
        np.savetxt(curve_csv, np.column_stack([np.arange(periods + 1), curve.I,
                                               curve.left_out]),
                   delimiter=",", header="n,I,left_out", comments="",
                   fmt=["%d", "%.17g", "%d"])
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
        from tumbler_ode import plotting

        if show:
            _err("drawing the panel (pattern, Poincare section, I(n)) ...")
        _note("while drawing the panel (the numbers above are complete; the panel files "
              "may be missing)")
        panel = plotting.case_panel(rbar, protocol, curve=curve,
                                    pattern_periods=pattern_periods, pattern_M=pattern_m,
                                    poincare_periods=poincare_periods)
        for p in plotting.save_figure(panel.figure, out):
            typer.echo(f"wrote {p}")


# --- end mix ---


# --- lyapunov, periodic-points, ftle (issue 8: dynamics; owner: tumbler_ode/dynamics.py) ---


def _shell_seed_points(rbar: float, eps: float, n: int):
    """`n` points spread evenly in area over the bulk zone of shell `rbar`."""
    from tumbler_ode.core import shells

    return shells.spread_points(rbar, eps, n)


@app.command("lyapunov")
def lyapunov_cmd(
    theta_z_deg: ThetaZDeg = 305.0,
    theta_x_deg: ThetaXDeg = 55.0,
    rbar: Annotated[float, typer.Option(help="Shell label (symmetric case).")] = 0.23,
    eps: Annotated[float | None, typer.Option(
        help="Layer depth of both rotations [default: 0.05].", show_default=False)] = None,
    eps_z: Annotated[float | None, typer.Option(
        help="z layer depth (volume mode; instead of --eps).")] = None,
    eps_x: Annotated[float | None, typer.Option(
        help="x layer depth (volume mode; instead of --eps).")] = None,
    point: Annotated[list[str] | None, typer.Option(
        "--point", help="Start point 'x,y,z' (repeat); default: --seeds points on the shell.")
    ] = None,
    seeds: Count("Points spread over the shell's bulk zone.") = 8,
    periods: Count("Periods averaged over.") = 2000,
    transient: Count("Periods discarded first.") = 0,
) -> None:
    """Lyapunov exponents per period (QR method), largest first: on the shell through each
    point (symmetric case; lambda_1 + lambda_2 ~ 0 is checked), or the three exponents in
    the volume when --eps-z/--eps-x differ."""
    from tumbler_ode.analysis import dynamics

    if eps is None and eps_z is None and eps_x is None:
        eps = 0.05
    ez, ex = _depths(eps, eps_z, eps_x)
    tz, tx = _angle(theta_z_deg, "--theta-z-deg"), _angle(theta_x_deg, "--theta-x-deg")
    seeds = model.check_int(seeds, "--seeds", 1)
    periods = model.check_periods(periods, 1, "--periods")
    transient = model.check_periods(transient, 0, "--transient")
    if point:
        pts = _points(point)
    else:
        _rbar(rbar, ez, "--eps" if eps_z is None else "--eps-z")
        pts = _shell_seed_points(rbar, ez, seeds)
    n = len(pts)
    _show_estimate(guard.Estimate(maps=2.0 * (periods + transient) * n * 3,
                                  memory=n * 64 * 8 + 2**20))
    protocol = Protocol(ez, ex, tz, tx)
    if ez == ex:
        res = dynamics.lyapunov(pts, protocol, periods, transient)
        mode = "on shells (tangent plane)"
    else:
        res = dynamics.lyapunov_3d(pts, protocol, periods, transient)
        mode = "in the volume"
    typer.echo(f"Lyapunov exponents per period {mode}, largest first: theta_z = "
               f"{theta_z_deg:g} deg, theta_x = {theta_x_deg:g} deg, eps_z = {ez:g}, "
               f"eps_x = {ex:g}, {periods} periods after {transient}")
    k = res.exponents.shape[-1]
    head = " ".join(f"{'lambda_' + str(i + 1):>12}" for i in range(k))
    typer.echo(f"{'point':>5} {'x':>10} {'y':>10} {'z':>10} {head} {'sum':>10}")
    check = dynamics.area_check(res) if k == 2 else None
    for i, (p, lam) in enumerate(zip(pts, res.exponents, strict=True)):
        vals = " ".join(f"{v:>12.6f}" for v in lam)
        flag = "" if check is None or check.ok[i] else "  <- |sum| above tolerance"
        typer.echo(f"{i:>5} {p[0]:>10.6f} {p[1]:>10.6f} {p[2]:>10.6f} {vals} "
                   f"{lam.sum():>10.2e}{flag}")
    lam1 = res.exponents[:, 0]
    typer.echo(f"largest exponent: mean {lam1.mean():.6f}, min {lam1.min():.6f}, "
               f"max {lam1.max():.6f}")
    if check is not None:
        typer.echo(check.text())


@app.command("periodic-points")
def periodic_points_cmd(
    theta_z_deg: ThetaZDeg = 180.0,
    theta_x_deg: ThetaXDeg = 180.0,
    rbar: RbarOpt = 0.62,
    eps: EpsOpt = None,
    period: Annotated[list[int] | None, typer.Option(
        "--period", help="Period k >= 1 (repeat for several; default 1 and 2).")] = None,
    seeds: Count("Newton seeds per direction of the chart.") = 24,
    tol: Annotated[float, typer.Option(
        help="Keep points with |P^k(p) - p| below this (> 0).")] = 1e-10,
) -> None:
    """Period-k points on a shell (Newton from a grid of seeds), with residuals and their
    class (elliptic / hyperbolic / parabolic from the trace of the 2x2 Jacobian)."""
    tz, tx = _angle(theta_z_deg, "--theta-z-deg"), _angle(theta_x_deg, "--theta-x-deg")
    eps = _eps(eps)
    rbar = _rbar(rbar, eps)
    ks = [model.check_int(k, "--period", 1) for k in (period or [1, 2])]
    seeds = model.check_int(seeds, "--seeds", 1)
    tol = model.check_positive(tol, "--tol")
    from tumbler_ode.analysis import dynamics

    typer.echo(f"periodic points: theta_z = {theta_z_deg:g} deg, theta_x = {theta_x_deg:g} deg, "
               f"Rbar = {rbar:g}, eps = {eps:g}")
    typer.echo(f"{'k':>2} {'x':>10} {'y':>10} {'z':>10} {'phi':>9} {'residual':>9} "
               f"{'trace':>10} {'det-1':>9} {'rot.no':>7} kind")
    for k in ks:
        pp = dynamics.periodic_points(rbar, Protocol.symmetric(eps, tz, tx), k, seeds, tol)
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
    eps: EpsOpt = None,
    periods: Count("Number of periods n (>= 1).") = 200,
    n_phi: Count("Grid cells in longitude.") = 120,
    n_y: Count("Grid cells in height.") = 60,
    out: Annotated[str | None, typer.Option(help="Write the field to this .npz file.")] = None,
    figure: Annotated[str | None, typer.Option(help="Write a PNG map of the field here.")] = None,
) -> None:
    """FTLE field after n periods on a shell's bulk zone (equal-area grid), with the
    regular (unmixed) area fraction it implies."""
    tz, tx = _angle(theta_z_deg, "--theta-z-deg"), _angle(theta_x_deg, "--theta-x-deg")
    eps = _eps(eps)
    rbar = _rbar(rbar, eps)
    periods = model.check_periods(periods, 1, "--periods")
    n_phi = model.check_int(n_phi, "--n-phi", 1)
    n_y = model.check_int(n_y, "--n-y", 1)
    if out is not None:
        if not out.endswith(".npz"):
            raise CLIError(f"--out {out!r}: expected a .npz path")
        guard.check_output(out, "file", "--out")
    if figure is not None:
        guard.check_output(figure, "file", "--figure")
    cells = n_phi * n_y
    _show_estimate(guard.Estimate(maps=2.0 * periods * cells * 4, memory=cells * 8 * 64),
                   "--n-phi/--n-y")
    from tumbler_ode.analysis import dynamics

    rf = dynamics.regular_fraction(rbar, Protocol.symmetric(eps, tz, tx), periods, n_phi=n_phi,
                                   n_y=n_y)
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
    dry_run: Annotated[bool, typer.Option(
        "--dry-run", help="Print the plan and its estimate, compute nothing.")] = False,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="Override a key, 'table.key=value' (repeatable).")] = None,
    progress: ProgressOpt = True,
) -> None:
    """Validate a scene, plan it (with its cost), and compute only the outputs it asks for.

    The outputs appear in OUT/<name>/ all at once, when every step is done; an interrupted
    or failed run leaves OUT/<name>/ as it was."""
    from tumbler_ode import scenes

    sc = scenes.load_scene(scene, set_ or ())
    guard.check_output(out, "dir")
    steps = scenes.plan_scene(sc)
    typer.echo(scenes.format_plan(sc, steps))
    est = scenes.estimate_plan(sc, steps)
    if dry_run:
        return
    est.refuse_if_too_big(f"{sc.source}")
    _note("before the first step; no output written; rerun the same command")
    try:
        res = scenes.run_scene(sc, out, log=typer.echo, progress=guard.progress_enabled(progress))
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
    eps: EpsOpt = None,
    eps_z: EpsZOpt = None,
    eps_x: EpsXOpt = None,
    theta_z_deg: ThetaZDeg = 45.0,
    theta_x_deg: ThetaXDeg = 65.0,
    periods: Count("Number of periods.") = 1,
    points: Count("Number of random points.") = 256,
    scipy_points: Count("Points for scipy methods (a subsample: scipy loops in Python).") = 32,
    seed: Count("Random seed of the points.") = 0,
) -> None:
    """Integrate random points with diffrax or scipy and print errors against the exact map
    (per rotation and per period), crossing mismatches and cost (nfev, steps, wall time per
    trajectory, compile time apart)."""
    from tumbler_ode.integrators import compare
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
    points = model.check_int(points, "--points", 1)
    scipy_points = model.check_int(scipy_points, "--scipy-points", 1)
    periods = model.check_periods(periods, 1, "--periods")
    seed = model.check_int(seed, "--seed", 0)
    ez, ex = _depths(eps, eps_z, eps_x)
    tz, tx = _angle(theta_z_deg, "--theta-z-deg"), _angle(theta_x_deg, "--theta-x-deg")
    pts = compare.random_points(points, seed)
    from tumbler_ode.integrators.methods import Scipy, integrator_for_solver

    protocol = Protocol(ez, ex, tz, tx)
    for s in solvers:
        is_scipy = s in reference.METHODS
        p = pts[: min(points, scipy_points)] if is_scipy else pts
        for rt in ([None] if (dt is not None and not is_scipy) else rtols):
            r = 1e-8 if rt is None else rt
            m = integrator_for_solver(s, r, r * atol_factor, events=events,
                                      dt=None if is_scipy else dt)
            if isinstance(m, Scipy) and not events:
                raise CLIError("--no-events: the scipy baseline always locates the crossings")
            c = compare.compare(p, protocol, periods, method=m)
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
    """Run every validation script; write report.md, PNG figures and results.json to --out.

    Each finished script's result is saved in OUT/sections/ at once: after an interrupt,
    `--resume` reuses them."""
    from tumbler_ode import validate

    if quick and full:
        raise CLIError("give --quick or --full, not both")
    names = [n.strip() for n in only.split(",") if n.strip()] if only else None
    validate.check_names(names)
    guard.check_output(out, "dir")
    res = validate.run_validation("full" if full else "quick", out, only=names,
                                  external=external, resume=resume, log=typer.echo)
    typer.echo(f"report: {res['report']} ({res['wall_s']:.0f} s)")
    for k in res["known"]:
        typer.echo(f"known limitation: {k}")
    if res["failed"]:
        raise CLIError(f"{len(res['failed'])} validation check(s) failed: "
                       + "; ".join(res["failed"][:5]))


# --- end validate ---


_EXITS = tuple({typer.Exit, *(getattr(m, "Exit", typer.Exit) for m in (_click_exc,))})
_ABORTS = tuple({typer.Abort, *(getattr(m, "Abort", typer.Abort) for m in (_click_exc,))})


def _invoke(args: list[str]):
    cmd = typer.main.get_command(app)
    with cmd.make_context("tumbler-ode", list(args)) as ctx:
        return cmd.invoke(ctx)


def _one_line(text) -> str:
    return " ".join(str(text).split())


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `tumbler-ode` console script; returns the exit code.

    SIGINT and SIGTERM are turned into `guard.Interrupted` while the command runs, so that
    it cleans up and the exit code says what happened (130, 143)."""
    args = sys.argv[1:] if argv is None else list(argv)
    _NOTE["text"] = ""
    try:
        with guard.interrupts():
            rv = _invoke(args)
    except guard.Interrupted as e:
        note = e.note or _NOTE["text"]
        _err(f"tumbler-ode: interrupted ({e.name})" + (f" {note}" if note else ""))
        return e.exit_code
    except KeyboardInterrupt:
        _err("tumbler-ode: interrupted (SIGINT)"
             + (f" {_NOTE['text']}" if _NOTE["text"] else ""))
        return 130
    except (CLIError, ValueError) as e:
        _err(f"tumbler-ode: error: {_one_line(e)}")
        return 2
    except MemoryError as e:
        _err(f"tumbler-ode: error: out of memory{': ' + _one_line(e) if str(e) else ''} "
             "(see the estimate printed first)")
        return 2
    except OSError as e:
        if e.errno == errno.EPIPE:  # output piped into a closed reader (| head)
            return 1
        where = e.filename if e.filename is not None else ""
        extra = f" -> {e.filename2}" if getattr(e, "filename2", None) else ""
        _err(f"tumbler-ode: error: {where}{extra}: {e.strerror or _one_line(e)}" if where
             else f"tumbler-ode: error: {_one_line(e)}")
        return 2
    except _EXITS as e:
        return int(getattr(e, "exit_code", 0) or 0)
    except _ABORTS:
        _err("tumbler-ode: aborted")
        return 1
    except _click_exc.ClickException as e:
        msg = _one_line(e.format_message())
        if msg:  # (a bare `tumbler-ode` prints the help, no error line)
            _err(f"tumbler-ode: error: {msg}")
        return e.exit_code
    if isinstance(rv, int) and not isinstance(rv, bool):
        return rv
    return 0


def _exit(code: int) -> None:  # pragma: no cover - ends the process
    """Exit with `code`. After an interrupt the command has already cleaned up (temporary
    folders removed, cluster closed, finished work saved), but the signal may have landed
    inside JAX/XLA (tracing, compilation threads), whose teardown at interpreter exit can
    then crash: flush the streams and end the process without that teardown."""
    if code in (130, 143):
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)
    sys.exit(code)


def _console() -> None:  # pragma: no cover
    _exit(main())


if __name__ == "__main__":  # pragma: no cover
    _exit(main())
