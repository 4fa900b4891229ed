"""`run`: run a scene file."""

from __future__ import annotations

from typing import Annotated

import typer
import typer.main

from tumbler_ode import guard
from tumbler_ode.cli._common import AllowLargeOpt, CLIError, ProgressOpt, app  # noqa: F401
from tumbler_ode.cli._common import compile_line as _compile_line
from tumbler_ode.cli._common import note as _note


@app.command("run")
def run_cmd(
    scene: Annotated[str, typer.Argument(help="A scene file (TOML), e.g. scenes/fig2b.toml.")],
    out: Annotated[str, typer.Option(help="Output folder: the scene writes OUT/<name>/.")] = "out",
    dry_run: Annotated[bool, typer.Option(
        "--dry-run", help="Print the plan and its estimate, compute nothing.")] = False,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="Override a key, 'table.key=value' (repeatable).")] = None,
    progress: ProgressOpt = True,
    allow_large: AllowLargeOpt = False,
) -> None:
    """Validate a scene, plan it (with its cost), and compute only the outputs it asks for.

    The outputs appear in OUT/<name>/ all at once, when every step is done; an interrupted
    or failed run leaves OUT/<name>/ as it was."""
    # lazy: --help must not import the numerical stack
    from tumbler_ode import scenes

    sc = scenes.load_scene(scene, set_ or ())
    guard.check_output(out, "dir")
    steps = scenes.plan_scene(sc)
    typer.echo(scenes.format_plan(sc, steps))
    est = scenes.estimate_plan(sc, steps)
    if dry_run:
        typer.echo(_compile_line(guard.OVERHEAD_S.get(est.method, 0.0)))
        return
    est.refuse_if_too_big(f"{sc.source}", allow_large=allow_large)
    typer.echo(_compile_line(guard.OVERHEAD_S.get(est.method, 0.0)))
    _note("before the first step; no output written; rerun the same command")
    try:
        res = scenes.run_scene(sc, out, log=typer.echo, progress=progress,
                               allow_large=allow_large)
    except RuntimeError as e:
        raise CLIError(f"{sc.source}: run failed (no output written): {e}") from None
    typer.echo(f"wrote {res.directory}/ ({', '.join(res.files)}) in "
               f"{res.manifest['timings']['total_s']:.1f} s")
