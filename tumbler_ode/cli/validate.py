"""`validate`: the validation suite."""

from __future__ import annotations

from typing import Annotated

import typer
import typer.main

from tumbler_ode import guard
from tumbler_ode.cli._common import CLIError, app  # noqa: F401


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
