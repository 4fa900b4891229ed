"""`study` and `study-plot`: the parametric study and its report."""

from __future__ import annotations

import os
from typing import Annotated, cast

import typer
import typer.main

from tumbler_ode import guard
from tumbler_ode.cli._common import (  # noqa: F401
    AllowLargeOpt,
    AtolOpt,
    CLIError,
    Count,
    MethodOpt,
    MTracersOpt,
    NBinsOpt,
    ProgressOpt,
    RtolOpt,
    SolverOpt,
    app,
    model,  # imported on first use
    np,  # imported on first use
)
from tumbler_ode.cli._common import err as _err
from tumbler_ode.cli._common import note as _note
from tumbler_ode.cli._common import parse_count as _count
from tumbler_ode.cli._common import parse_floats as _parse_floats
from tumbler_ode.cli._common import solver_opts as _solver_opts


@app.command("study")
def study_cmd(
    store: Annotated[str, typer.Argument(help="zarr store (created, or resumed if it exists).")],
    eps: Annotated[str, typer.Option(help="Layer depths, comma-separated.")] = "0.15,0.05",
    theta_start: Annotated[float, typer.Option(help="First angle, degrees (both axes).")] = 5.0,
    theta_step: Annotated[float, typer.Option(help="Angle step, degrees.")] = 25.0,
    theta_stop: Annotated[float, typer.Option(help="Last angle, degrees (included).")] = 355.0,
    theta_z: Annotated[str | None, typer.Option(help="Explicit theta_z list, degrees.")] = None,
    theta_x: Annotated[str | None, typer.Option(help="Explicit theta_x list, degrees.")] = None,
    protocols: Annotated[str | None, typer.Option(
        help="A list of protocols instead of the grid: 'TZ,TX[,EPS]; ...' in degrees (no "
             "EPS: every --eps). Only these runs are computed.")] = None,
    protocols_file: Annotated[str | None, typer.Option(
        help="Protocols from a .toml ([[protocol]] tables: theta_z_deg, theta_x_deg[, eps]) "
             "or .csv file (header theta_z_deg,theta_x_deg[,eps]); see docs/STUDY.md.")
    ] = None,
    diagonal: Annotated[bool, typer.Option(
        "--diagonal", help="Only theta_z = theta_x over the angle grid (--theta-start/step/"
        "stop or --theta-z), at every --eps.")] = False,
    line: Annotated[str | None, typer.Option(
        help="Protocols on a line: 'TZ0,TX0,TZ1,TX1,N' (N equispaced points, ends "
             "included, degrees), at every --eps.")] = None,
    shells: Annotated[int, Count("Shells per eps: Rbar from eps+0.1 to 0.95.")] = 10,
    rbar: Annotated[str | None, typer.Option(help="Explicit Rbar list (all eps).")] = None,
    periods: Annotated[int, Count("Periods p (>= 2: the fit needs 3 samples).")] = 200,
    n_bins: NBinsOpt = 14,
    m_tracers: MTracersOpt = 10,
    method: MethodOpt = "exact",
    solver: SolverOpt = None,
    rtol: RtolOpt = None,
    atol: AtolOpt = None,
    scheduler: Annotated[str, typer.Option(
        help="'local' (LocalCluster on 127.0.0.1), 'none' (in process) or a scheduler "
             "address (tcp://... or tls://..., see docs/STUDY.md).")] = "local",
    workers: Annotated[int | None, typer.Option(
        help="Local workers (default: cores).", parser=_count)] = None,
    threads_per_worker: Annotated[int | None, typer.Option(
        "--threads", "--threads-per-worker",
        help="XLA threads per local worker (default: cores / workers).", parser=_count)] = None,
    memory_limit: Annotated[str, typer.Option(
        help="Memory limit of each local worker ('1.5GiB', 'auto' = memory / workers, "
             "'none' = no limit; 0 is refused).")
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
    verify: Annotated[bool, typer.Option(
        "--verify", help="Check the store and report every task that is missing, corrupt "
        "(unreadable chunk, checksum mismatch) or inconsistent; change nothing (exit 1 if "
        "any is corrupt or inconsistent). A plain rerun recomputes exactly those.")] = False,
    progress: ProgressOpt = True,
    allow_large: AllowLargeOpt = False,
) -> int | None:
    """Run (or resume) the parametric study (the paper's by default, or a list of
    protocols: --protocols, --protocols-file, --diagonal, --line) into a zarr store."""
    # lazy: --help must not import the numerical stack
    from tumbler_ode import study
    from tumbler_ode.methods import method_from_name
    from tumbler_ode.study import cluster

    if verify:
        return _verify(store)

    eps_l = cast(list[float], _parse_floats(eps, "--eps"))  # a str: never None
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
    plist = _protocol_list(protocols, protocols_file, diagonal, line, tz, theta_x)
    rb = _parse_floats(rbar, "--rbar")
    shells = model.check_int(shells, "--shells", 1)
    periods = model.check_periods(periods, 2, "--periods")
    n_bins = model.check_int(n_bins, "--N", 1)
    m_tracers = model.check_int(m_tracers, "--M", 1)
    opts = _solver_opts(method, solver, rtol, atol)
    workers = model.check_optional_int(workers, "--workers", 1)
    threads_per_worker = model.check_optional_int(threads_per_worker, "--threads", 1)
    max_runs = model.check_optional_int(max_runs, "--max-runs", 0)
    try:
        cluster.memory_limit_bytes(memory_limit)
    except ValueError as e:
        raise CLIError(f"--memory-limit {memory_limit!r}: {e}") from None
    dash = None if dashboard_address.strip().lower() in ("none", "") else dashboard_address
    try:
        cluster.check_dashboard_address(dash)
    except ValueError as e:
        raise CLIError(f"--dashboard-address: {e}") from None
    if scheduler not in ("local", "none") and "://" not in scheduler:
        raise CLIError(f"--scheduler {scheduler!r}: expected 'local', 'none' or an address "
                       "like 'tcp://host:8786'")
    params = study.study_params(
        eps=eps_l, theta_z_deg=tz, theta_x_deg=tx, n_shells=shells, rbar=rb, periods=periods,
        N=n_bins, M=m_tracers, method=method_from_name(method, **opts), protocols_deg=plist)
    guard.check_output(store, "dir", option="STORE")
    if dry_run:
        typer.echo(study.plan_study(store, params, workers, scheduler, memory_limit,
                                    allow_large, extend))
        return None
    _note("before the first run; rerun the same command")
    study.run_study(store, params, scheduler=scheduler, n_workers=workers,
                    threads_per_worker=threads_per_worker, max_runs=max_runs,
                    progress=progress, log=typer.echo, warn=_err,
                    memory_limit=memory_limit, dashboard_address=dash, extend=extend,
                    allow_large=allow_large)
    return None


def _protocol_list(protocols, protocols_file, diagonal, line, theta_grid, theta_x):
    """The protocols of at most one of `--protocols`, `--protocols-file`, `--diagonal`,
    `--line` (`None`: the grid)."""
    # lazy: --help must not import the numerical stack
    from tumbler_ode import study

    given = [n for n, v in (("--protocols", protocols), ("--protocols-file", protocols_file),
                            ("--diagonal", diagonal or None), ("--line", line))
             if v is not None]
    if len(given) > 1:
        raise CLIError(f"{' and '.join(given)}: give one list of protocols")
    if given and theta_x is not None:
        raise CLIError(f"--theta-x is a grid option; {given[0]} lists the protocols itself")
    if protocols is not None:
        return study.parse_protocols(protocols, "--protocols")
    if protocols_file is not None:
        return study.read_protocols(protocols_file)
    if diagonal:
        return study.diagonal(theta_grid)
    if line is not None:
        v = _parse_floats(line, "--line") or []
        if len(v) != 5 or v[4] != int(v[4]):
            raise CLIError(f"--line {line!r}: expected 'TZ0,TX0,TZ1,TX1,N' (degrees, N a "
                           "whole number >= 2)")
        return study.line(v[0:2], v[2:4], int(v[4]))
    return None


def _verify(store: str) -> int:
    """`study --verify STORE`: one line per corrupt or inconsistent task, then the counts."""
    # lazy: --help must not import the numerical stack
    from tumbler_ode.study import store as _store

    if not os.path.isdir(store):
        raise CLIError(f"STORE {store!r}: no study store there")
    rep = _store.verify_store(store)
    for line in rep.lines():
        typer.echo(line)
    typer.echo(f"{store}: {rep.summary()}")
    if rep.bad:
        typer.echo(f"rerun 'tumbler-ode study {store}' with its parameters to recompute the "
                   f"{len(rep.bad)} damaged and {len(rep.missing)} missing task(s)")
        return 1
    return 0


@app.command("study-plot")
def study_plot_cmd(
    store: Annotated[str, typer.Argument(help="A study store written by 'tumbler-ode study'.")],
    out: Annotated[str, typer.Option(help="Output directory.")] = "study_out",
    fit_periods: Annotated[int | None, typer.Option(
        help="Refit tau, bias over n = 0..FIT_PERIODS from the stored I(n).", parser=_count)
    ] = None,
) -> None:
    """Figures, per-run CSV table and findings table from a study store."""
    # lazy: --help must not import the numerical stack
    from tumbler_ode.study import plots as study_plots

    if fit_periods is not None:
        fit_periods = model.check_periods(fit_periods, 2, "--fit-periods")
    guard.check_output(out, "dir")
    _note("(the files written so far may be incomplete; rerun the same command)")
    paths = study_plots.study_report(store, out, fit_periods, option="--fit-periods")
    for p in paths:
        typer.echo(p)
