"""`version` and `map`: the exact map of given points."""

from __future__ import annotations

from typing import Annotated

import typer
import typer.main

from tumbler_ode import guard
from tumbler_ode import progress as progress_lines
from tumbler_ode.cli._common import (  # noqa: F401
    AllowLargeOpt,
    Count,
    EpsOpt,
    EpsXOpt,
    EpsZOpt,
    ProgressOpt,
    Protocol,  # imported on first use
    ThetaXDeg,
    ThetaZDeg,
    app,
    model,  # imported on first use
    note,
    np,  # imported on first use
    parse_angle,
    parse_depths,
    parse_points,
    show_estimate,
)


@app.command()
def version() -> None:
    """Print the versions of tumbler_ode and of the numerical stack."""
    # lazy: `--help` and option errors must not import the numerical stack
    import diffrax
    import equinox
    import jax
    import jaxlib
    import optimistix

    from tumbler_ode import __version__

    typer.echo(f"tumbler_ode {__version__}")
    for mod in (jax, jaxlib, diffrax, equinox, optimistix, np):
        typer.echo(f"  {mod.__name__} {mod.__version__}")
    x64 = jax.config.jax_enable_x64  # type: ignore[attr-defined]  # an option, set at runtime
    typer.echo(f"  float64 enabled: {x64}")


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
    periods: Annotated[int, Count("Number of periods.")] = 1,
    every: Annotated[int, Count("Print every k-th period (and the last).")] = 1,
    progress: ProgressOpt = True,
    allow_large: AllowLargeOpt = False,
) -> None:
    """Map points with the exact solution and print a table of their positions
    (computed in blocks: memory stays small whatever --periods)."""
    pts = parse_points(point)
    ez, ex = parse_depths(eps, eps_z, eps_x)
    tz, tx = parse_angle(theta_z_deg, "--theta-z-deg"), parse_angle(theta_x_deg, "--theta-x-deg")
    periods = model.check_periods(periods, 0, "--periods")
    every = model.check_int(every, "--every", 1)
    n = len(pts)
    block = int(max(1, min(periods, MAP_BLOCK_BYTES // (24 * n))))
    rows = n * (periods // every + 1 + (periods % every != 0))
    # time: the batched rate, plus the scan's cost per period (2.5 us, measured: 1e7 periods
    # of one point in 25 s) and per printed row (~3 us)
    show_estimate(guard.Estimate(maps=2.0 * periods * n, memory=2 * (block + 1) * n * 24,
                                  extra_s=rows * 3e-6 + periods * MAP_PERIOD_S,
                                  what=f"blocks of {block} periods"), "--periods", allow_large)
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode.core import exact

    protocol = Protocol(ez, ex, tz, tx)
    typer.echo(
        f"exact map: theta_z = {theta_z_deg:g} deg, theta_x = {theta_x_deg:g} deg, "
        f"eps_z = {ez:g}, eps_x = {ex:g}"
    )
    typer.echo(f"{'point':>5} {'period':>6} {'x':>20} {'y':>20} {'z':>20}")
    bar = None
    if progress and periods > block:  # a bar on a terminal, lines in a log
        bar = progress_lines.bar(periods, unit="period", desc="map")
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
            note(f"after {start} of {periods} periods (the rows printed are complete)")
            if start >= periods:
                break
        if single:
            for rows_i in by_point:
                for line in rows_i:
                    typer.echo(line)
    finally:
        if bar is not None:
            bar.close()
