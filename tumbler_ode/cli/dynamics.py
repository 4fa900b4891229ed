"""`lyapunov`, `ftle`: dynamics of the map (`periodic-points` is an alias in `orbits`)."""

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
    Protocol,  # imported on first use
    RbarOpt,
    ThetaXDeg,
    ThetaZDeg,
    app,
    model,  # imported on first use
    np,  # imported on first use
    parse_angle,
    parse_count,
    parse_depths,
    parse_eps,
    parse_points,
    parse_rbar,
    show_estimate,
)


def _shell_seed_points(rbar: float, eps: float, n: int):
    """`n` points spread evenly in area over the bulk zone of shell `rbar`."""
    # lazy: `--help` and option errors must not import the numerical stack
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
    seeds: Annotated[int, Count("Points spread over the shell's bulk zone.")] = 8,
    periods: Annotated[int, Count("Periods averaged over.")] = 2000,
    transient: Annotated[int, Count("Periods discarded first.")] = 0,
    allow_large: AllowLargeOpt = False,
) -> None:
    """Lyapunov exponents per period (QR method), largest first: on the shell through each
    point (symmetric case; lambda_1 + lambda_2 ~ 0 is checked), or the three exponents in
    the volume when --eps-z/--eps-x differ."""
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode.analysis import dynamics

    if eps is None and eps_z is None and eps_x is None:
        eps = 0.05
    ez, ex = parse_depths(eps, eps_z, eps_x)
    tz, tx = parse_angle(theta_z_deg, "--theta-z-deg"), parse_angle(theta_x_deg, "--theta-x-deg")
    seeds = model.check_int(seeds, "--seeds", 1)
    periods = model.check_periods(periods, 1, "--periods")
    transient = model.check_periods(transient, 0, "--transient")
    if point:
        pts = parse_points(point)
    else:
        parse_rbar(rbar, ez, "--eps" if eps_z is None else "--eps-z")
        pts = _shell_seed_points(rbar, ez, seeds)
    n = len(pts)
    show_estimate(guard.Estimate(maps=2.0 * (periods + transient) * n * 3,
                                  memory=n * 64 * 8 + 2**20,
                                  extra_s=(periods + transient) * 2.5e-6),
                   "--periods/--seeds", allow_large)
    protocol = Protocol(ez, ex, tz, tx)
    with guard.allow_large(allow_large):
        if ez == ex:
            res = guard.interruptible(dynamics.lyapunov, pts, protocol, periods, transient)
            mode = "on shells (tangent plane)"
        else:
            res = guard.interruptible(dynamics.lyapunov_3d, pts, protocol, periods, transient)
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


@app.command("ftle")
def ftle_cmd(
    theta_z_deg: ThetaZDeg = 180.0,
    theta_x_deg: ThetaXDeg = 180.0,
    rbar: RbarOpt = 0.62,
    eps: EpsOpt = None,
    periods: Annotated[int, Count("Number of periods n (>= 1).")] = 200,
    n_phi: Annotated[int, Count("Grid cells in longitude.")] = 120,
    n_y: Annotated[int, Count("Grid cells in height.")] = 60,
    out: Annotated[str | None, typer.Option(help="Write the field to this .npz file.")] = None,
    figure: Annotated[str | None, typer.Option(help="Write a PNG map of the field here.")] = None,
    allow_large: AllowLargeOpt = False,
) -> None:
    """FTLE field after n periods on a shell's bulk zone (equal-area grid), with the
    regular (unmixed) area fraction it implies."""
    tz, tx = parse_angle(theta_z_deg, "--theta-z-deg"), parse_angle(theta_x_deg, "--theta-x-deg")
    eps = parse_eps(eps)
    rbar = parse_rbar(rbar, eps)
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
    show_estimate(guard.Estimate(maps=2.0 * periods * cells * 4, memory=cells * 8 * 64,
                                  extra_s=periods * 2.5e-6),
                   "--periods/--n-phi/--n-y", allow_large)
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode.analysis import ftle

    with guard.allow_large(allow_large):
        rf = guard.interruptible(ftle.regular_fraction, rbar,
                                 Protocol.symmetric(eps, tz, tx), periods, n_phi=n_phi,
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
        # lazy: matplotlib is heavy and only needed for a figure
        import matplotlib

        matplotlib.use("Agg")
        # lazy: matplotlib is heavy and only needed for a figure
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 3.2), constrained_layout=True)
        im = ax.pcolormesh(rf.field.phi, rf.field.y, f, shading="nearest", cmap="magma")
        fig.colorbar(im, ax=ax, label="FTLE per period")
        ax.set_xlabel(r"$\varphi$ = atan2(x, z)")
        ax.set_ylabel("y")
        fig.savefig(figure, dpi=150)
        plt.close(fig)
        typer.echo(f"  wrote {figure}")
