"""`validate`: the validation suite.

The suite is not part of the installed package: it is the repository's `validation/`
folder, whose `harness.py` runs the scripts next to it. `--suite DIR` (default
`./validation`, from the current folder) says where it is; the command loads
`DIR/harness.py` and calls its `run_validation`.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Annotated

import typer
import typer.main

from tumbler_ode import compilation_cache, guard
from tumbler_ode.cli._common import CLIError, app  # noqa: F401

#: The suite's folder when `--suite` is not given, relative to the current folder.
DEFAULT_SUITE = "./validation"


def load_harness(suite: str | Path = DEFAULT_SUITE):
    """The harness module of the validation suite in folder `suite` (`suite/harness.py`),
    imported as the module `harness` (the name its scripts import it by).

    **Raises:** `CLIError` (one line) when the folder or its `harness.py` is missing.
    """
    d = Path(suite)
    path = d / "harness.py"
    if not path.is_file():
        where = f"{suite}" if d.is_dir() else f"{suite} (no such folder)"
        raise CLIError(f"no validation suite at {where}: run from the repository root or "
                       f"give --suite DIR (a folder with harness.py)")
    path = path.resolve()
    mod = sys.modules.get("harness")
    if mod is not None and Path(getattr(mod, "__file__", "") or "").resolve() == path:
        return mod
    spec = importlib.util.spec_from_file_location("harness", path)
    if spec is None or spec.loader is None:  # pragma: no cover
        raise CLIError(f"cannot load {path}")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["harness"] = mod       # the scripts' `import harness` gives this module
    if str(path.parent) not in sys.path:
        sys.path.insert(0, str(path.parent))
    try:
        spec.loader.exec_module(mod)
    except Exception:
        sys.modules.pop("harness", None)
        raise
    return mod


@app.command("validate")
def validate_cmd(
    quick: Annotated[bool, typer.Option("--quick", help="CI mode (default): minutes.")] = False,
    full: Annotated[bool, typer.Option("--full", help="Full mode: the committed report.")] = False,
    out: Annotated[str, typer.Option(help="Report folder.")] = "validation_report",
    only: Annotated[str | None, typer.Option(
        help="Comma-separated scripts (never_silent, work_precision, convergence, hard_cases, "
             "chaos, dynamics_orbits, diffusion, pwi, paper).")] = None,
    external: Annotated[bool, typer.Option(
        help="Include the other subsystems' benchmark/figure scripts.")] = True,
    resume: Annotated[bool, typer.Option(
        help="Reuse the scripts' results saved in --out by an earlier run.")] = False,
    suite: Annotated[str, typer.Option(
        help="The validation suite's folder (with harness.py): the repository's "
             "validation/.")] = DEFAULT_SUITE,
) -> None:
    """Run every validation script; write report.md, PNG figures and results.json to --out.

    Each finished script's result is saved in OUT/sections/ at once: after an interrupt,
    `--resume` reuses them. The compilation cache is off here: the report's compile times
    are compilations."""
    if quick and full:
        raise CLIError("give --quick or --full, not both")
    V = load_harness(suite)
    # the report gives compile times per solver: they must be compilations, not cache reads
    compilation_cache.disable()
    names = [n.strip() for n in only.split(",") if n.strip()] if only else None
    V.check_names(names)
    guard.check_output(out, "dir")
    res = V.run_validation("full" if full else "quick", out, only=names,
                           external=external, resume=resume, log=typer.echo)
    typer.echo(f"report: {res['report']} ({res['wall_s']:.0f} s)")
    for k in res["known"]:
        typer.echo(f"known limitation: {k}")
    if res["failed"]:
        raise CLIError(f"{len(res['failed'])} validation check(s) failed: "
                       + "; ".join(res["failed"][:5]))
