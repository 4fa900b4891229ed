"""`mix`: the intensity of segregation on one shell, its fit and panel."""

from __future__ import annotations

import os
from typing import Annotated

import typer
import typer.main

from tumbler_ode import guard
from tumbler_ode import progress as progress_lines
from tumbler_ode.cli._common import (  # noqa: F401
    AllowLargeOpt,
    AtolOpt,
    CLIError,
    Count,
    MethodOpt,
    MTracersOpt,
    NBinsOpt,
    ProgressOpt,
    Protocol,  # imported on first use
    RtolOpt,
    SolverOpt,
    ThetaXDeg,
    ThetaZDeg,
    app,
    err,
    model,  # imported on first use
    note,
    np,  # imported on first use
    parse_angle,
    parse_eps,
    parse_floats,
    parse_rbar,
    show_estimate,
    solver_opts,
)


@app.command("mix")
def mix_cmd(
    theta_z_deg: ThetaZDeg = 45.0,
    theta_x_deg: ThetaXDeg = 65.0,
    rbar: Annotated[float, typer.Option(help="Shell label Rbar, in (eps, 1).")] = 0.5,
    eps: Annotated[float, typer.Option(help="Layer depth of both rotations.")] = 0.15,
    periods: Annotated[int, Count("Periods p of I(n) (>= 2: the fit needs 3 samples).")] = 200,
    n_bins: NBinsOpt = 14,
    m_tracers: MTracersOpt = 10,
    method: MethodOpt = "exact",
    solver: SolverOpt = None,
    rtol: RtolOpt = None,
    atol: AtolOpt = None,
    out: Annotated[str | None, typer.Option(
        help="Panel file stem (writes STEM.png and STEM.pdf; a folder: the default stem "
             "in it); default mix_tz.._tx.._R.._eps..")] = None,
    plot: Annotated[bool, typer.Option(help="Write the combined panel.")] = True,
    pattern_periods: Annotated[int, Count("Periods of the pattern.")] = 100,
    pattern_m: Annotated[int, Count(
        "Tracers per bin and direction of the pattern.", "--pattern-M")] = 40,
    poincare_periods: Annotated[int, Count("Periods of the Poincare section.")] = 1000,
    curve_csv: Annotated[str | None, typer.Option(
        "--curve", help="Also write I(n) and the left-out count to this CSV file "
        "(n,I,left_out; full float64 precision).")] = None,
    progress: ProgressOpt = True,
    allow_large: AllowLargeOpt = False,
) -> None:
    """Intensity of segregation on one shell: print tau, bias, R^2, RMSE; write the panel."""
    parse_angle(theta_z_deg, "--theta-z-deg"), parse_angle(theta_x_deg, "--theta-x-deg")
    eps = parse_eps(eps)
    rbar = parse_rbar(rbar, eps)
    periods = model.check_periods(periods, 2, "--periods")
    n_bins = model.check_int(n_bins, "--N", 1)
    m_tracers = model.check_int(m_tracers, "--M", 1)
    opts = solver_opts(method, solver, rtol, atol)
    pattern_periods = model.check_periods(pattern_periods, 0, "--pattern-periods")
    pattern_m = model.check_int(pattern_m, "--pattern-M", 1)
    poincare_periods = model.check_periods(poincare_periods, 1, "--poincare-periods")
    if curve_csv is not None:
        guard.check_output(curve_csv, "file", option="--curve")
    if plot:
        stem = f"mix_tz{theta_z_deg:g}_tx{theta_x_deg:g}_R{rbar:g}_eps{eps:g}"
        if out is not None and not out.strip():
            raise CLIError(f"--out {out!r}: empty; give a file stem such as 'panel' (writes "
                           "panel.png and panel.pdf) or a folder")
        if out is None:
            out = stem
        elif os.path.isdir(out) or out.endswith(("/", os.sep)) or \
                os.path.basename(out) in (".", ".."):
            # a folder where a file stem is meant: the default stem inside it
            out = os.path.join(out, stem)
            err(f"--out names a folder: the panel is written as {out}.png and {out}.pdf")
        for suffix in ("png", "pdf"):
            guard.check_output(f"{out}.{suffix}", "file")
    show = progress  # a bar on a terminal, lines in a log (tumbler_ode.progress)
    tracers = n_bins**2 * m_tracers**2
    maps = 2.0 * periods * tracers
    mem = tracers * 24 * 8 + (periods + 1) * (80 if opts or show else 16)
    if plot:
        p_tr = n_bins**2 * pattern_m**2
        maps += 2.0 * pattern_periods * p_tr + 2.0 * poincare_periods * 16
        mem = max(mem, p_tr * 24 * 8 + (poincare_periods + 1) * 16 * 24)
    # the option the refusal names: the one behind the largest buffers
    parts = {"--N/--M": tracers * 24 * 8, "--periods": (periods + 1) * 80}
    if plot:
        parts["--N/--pattern-M"] = n_bins**2 * pattern_m**2 * 24 * 8
        parts["--poincare-periods"] = (poincare_periods + 1) * 16 * 24
    show_estimate(guard.Estimate(maps=maps, memory=mem, method=method,
                                  what=f"{tracers} tracers, I(n) for n = 0..{periods}"),
                   max(parts, key=lambda k: parts[k]), allow_large)
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode.analysis import mixing

    note("before I(n) was complete; nothing was written")
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode.methods import method_from_name

    protocol = Protocol.symmetric_deg(eps, theta_z_deg, theta_x_deg)
    curve = mixing.intensity_curve(rbar, protocol, periods, N=n_bins, M=m_tracers,
                                   method=method_from_name(method, **opts), progress=show,
                                   allow_large=allow_large)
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
    names = mixing.fit_statuses(int(fit.flags))
    if len(names) > 1:
        typer.echo(f"every status that applies: {', '.join(names)}")
    lo = 100 * curve.left_out_fraction[1:].mean()
    typer.echo(f"left out (in the flowing layer): mean {lo:.2f}% of {curve.n_tracers} tracers; "
               f"I({periods}) = {curve.I[-1]:.6g}")
    if plot:
        # lazy: `--help` and option errors must not import the numerical stack
        from tumbler_ode import plotting

        if show:
            err("drawing the panel (pattern, Poincare section, I(n)) ...")
        note("while drawing the panel (the numbers above are complete; the panel files "
              "may be missing)")
        panel = plotting.case_panel(rbar, protocol, curve=curve,
                                    pattern_periods=pattern_periods, pattern_M=pattern_m,
                                    poincare_periods=poincare_periods)
        for p in plotting.save_figure(panel.figure, out):
            typer.echo(f"wrote {p}")


def _peclet_sweep(band, runs: int, log_lines: bool, **kwargs):
    """`band.peclet_sweep(**kwargs)`, saying which run starts ("peclet: run 2 of 5, Pe =
    1000") and, when `log_lines`, a progress line every ~15 s over the curves (done/total,
    rate, time left: `tumbler_ode.progress`)."""
    lines = progress_lines.bar(runs, desc="peclet", unit="curve", enabled=log_lines)

    def on_run(k, v):
        err(f"peclet: run {k + 1} of {runs}, Pe = {v:g}")
        if lines is not None and k > 0:  # the run before this one is done
            lines.update(1)

    try:
        sw = band.peclet_sweep(**kwargs, on_run=on_run)
        if lines is not None:
            lines.update(1)
    finally:
        if lines is not None:
            lines.close()
    return sw


@app.command("peclet")
def peclet_cmd(
    theta_z_deg: ThetaZDeg = 90.0,
    theta_x_deg: ThetaXDeg = 90.0,
    rbar: Annotated[float, typer.Option(help="Shell the tracers are seeded on, in (eps, 1).")
                    ] = 0.7,
    eps: Annotated[float, typer.Option(help="Layer depth of both rotations.")] = 0.15,
    periods: Annotated[int, Count("Periods p of each I(n) (>= 2: the fit needs 3 "
                                  "samples).")] = 50,
    pe: Annotated[str, typer.Option(
        help="Peclet numbers Pe = 1/D, comma-separated (e.g. 1e2,1e3,1e4,1e5).")
                  ] = "1e2,1e3,1e4,1e5",
    band_width: Annotated[float, typer.Option(
        help="Half-width w of the band of shell labels Rbar +- w where I(n) is measured, "
        "in (0, 1).")] = 0.05,
    n_bins: NBinsOpt = 14,
    m_tracers: MTracersOpt = 10,
    method: Annotated[str, typer.Option(
        help="The diffusion method (its D is 1/Pe): split (Fickian, split-step) | sde.")
                      ] = "split",
    where: Annotated[str, typer.Option(help="Where the tracers diffuse: layer | "
                                       "everywhere.")] = "layer",
    dt: Annotated[float | None, typer.Option(help="Step of the diffusion method "
                                             "(radians of rotation; default its own).")
                  ] = None,
    seed: Annotated[int, Count("Seed of the Brownian paths (the same seed gives the same "
                               "numbers).", "--seed")] = 0,
    deterministic: Annotated[bool, typer.Option(
        help="Also the exact map (Pe = inf) on the same tracers.")] = True,
    csv: Annotated[str, typer.Option(
        "--csv", help="One row per Pe: tau, bias, R^2, RMSE, status, ...")] = "peclet.csv",
    curves_csv: Annotated[str, typer.Option(
        "--curves", help="n and one I(n) column per Pe (full float64 precision).")
                          ] = "peclet_curves.csv",
    out: Annotated[str | None, typer.Option(
        help="Figure file stem (writes .png and .pdf); default peclet_tz.._tx.._R.._eps..")
                   ] = None,
    plot: Annotated[bool, typer.Option(help="Write the figure (bias and tau against Pe, "
                                       "I(n)).")] = True,
    progress: ProgressOpt = True,
) -> None:
    """Peclet sweep on a band of shells: tracers seeded on shell Rbar diffuse; I(n) in the
    band Rbar +- w, tau and bias against Pe = 1/D (one seed for every Pe)."""
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode.analysis import band
    from tumbler_ode.methods import METHODS, method_from_name

    parse_angle(theta_z_deg, "--theta-z-deg"), parse_angle(theta_x_deg, "--theta-x-deg")
    eps = parse_eps(eps)
    rbar = parse_rbar(rbar, eps)
    periods = model.check_periods(periods, 2, "--periods")
    pes = parse_floats(pe, "--pe") or []
    for v in pes:
        model.check_positive(v, "--pe")
    width = band.check_width(band_width, "--band-width")
    n_bins = model.check_int(n_bins, "--N", 1)
    m_tracers = model.check_int(m_tracers, "--M", 1)
    diffusing = [k for k, c in METHODS.items() if hasattr(c, "with_diffusion")]
    if method not in diffusing:
        raise CLIError(f"--method {method!r} has no diffusion: expected one of {diffusing}")
    opts: dict = {"where": where, "seed": seed}
    if dt is not None:
        opts["dt"] = dt
    try:
        base = method_from_name(method, **opts)
    except ValueError as e:
        raise CLIError(f"--method {method} --where/--dt/--seed: {e}") from None
    for path, name in ((csv, "--csv"), (curves_csv, "--curves")):
        guard.check_output(path, "file", option=name)
    if plot:
        if out is None:
            out = f"peclet_tz{theta_z_deg:g}_tx{theta_x_deg:g}_R{rbar:g}_eps{eps:g}"
        for suffix in ("png", "pdf"):
            guard.check_output(f"{out}.{suffix}", "file")
    show = guard.progress_enabled(progress)
    tracers = n_bins**2 * m_tracers**2
    runs = len(pes) + bool(deterministic)
    show_estimate(guard.Estimate(
        maps=2.0 * periods * tracers * len(pes), memory=tracers * 24 * 8 + runs * (periods + 1)
        * 40, method=base.name, extra_s=2.0 * periods * tracers / guard.RATES["exact"],
        what=f"{tracers} tracers, {runs} curves I(n) for n = 0..{periods}"), "--periods")
    note("before the sweep was complete; nothing was written")
    protocol = Protocol.symmetric_deg(eps, theta_z_deg, theta_x_deg)

    # in a log (not a terminal, where the sweep draws its own bars): lines over the curves
    sw = _peclet_sweep(band, runs, progress and not show, rbar=rbar, protocol=protocol,
                       periods=periods, pe=pes, method=base, width=width, N=n_bins,
                       M=m_tracers, deterministic=deterministic, progress=show)
    rows = sw.rows()
    note("while writing the results (some files may be missing)")
    band.write_sweep(rows, list(sw.I), csv, curves_csv)
    typer.echo(f"peclet: theta_z = {theta_z_deg:g} deg, theta_x = {theta_x_deg:g} deg, "
               f"Rbar = {rbar:g} +- {width:g}, eps = {eps:g}, p = {periods}, N = {n_bins}, "
               f"M = {m_tracers}, {sw.method.split(' D=')[0]}")
    for r in rows:
        typer.echo(f"Pe = {r['Pe']:<8g} tau = {r['tau']:<10.4g} bias = {r['bias']:<10.4g} "
                   f"status = {r['status']:<16} outside the band at n = {periods}: "
                   f"{100 * r['outside_last'] / tracers:.1f}%")
    typer.echo(f"wrote {csv}")
    typer.echo(f"wrote {curves_csv}")
    if plot:
        # lazy: `--help` and option errors must not import the numerical stack
        from tumbler_ode import plotting

        fig = plotting.peclet_figure(
            rows, list(sw.I), 1.0 / m_tracers**2, label=sw.method.split(" D=")[0],
            measure=f"band {rbar:g} $\\pm$ {width:g}",
            title=plotting.param_title(rbar, protocol, f"0..{periods}",
                                       prefix=f"Péclet sweep, {tracers} tracers"))
        for p in plotting.save_figure(fig, out):
            typer.echo(f"wrote {p}")
