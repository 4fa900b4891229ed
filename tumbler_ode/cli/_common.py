"""What every command shares: the typer app, `CLIError`, the option types and the option
validators (messages name the option as typed, in the user's units)."""

from __future__ import annotations

import importlib
import os
from typing import TYPE_CHECKING, Annotated

import typer
import typer.core
import typer.main

from tumbler_ode import compilation_cache, guard


class _Lazy:
    """A module (or one of its attributes) imported on first use: the command modules
    name `model` and `Protocol` at import time, and `--help` must not import JAX."""

    def __init__(self, module: str, attr: str | None = None):
        self._where = (module, attr)

    def _target(self):
        module, attr = self._where
        m = importlib.import_module(module)
        return m if attr is None else getattr(m, attr)

    def __getattr__(self, name):
        return getattr(self._target(), name)

    def __call__(self, *args, **kwargs):
        return self._target()(*args, **kwargs)


if TYPE_CHECKING:
    import numpy as np

    from tumbler_ode.analysis import stability
    from tumbler_ode.core import model
    from tumbler_ode.core.protocol import Protocol
else:
    np = _Lazy("numpy")
    model = _Lazy("tumbler_ode.core.model")
    stability = _Lazy("tumbler_ode.analysis.stability")
    Protocol = _Lazy("tumbler_ode.core.protocol", "Protocol")


class CLIError(Exception):
    """An error to report to the user as one line (exit code 2)."""


def parse_count(text) -> int:
    """Parse a count option: a whole number, also written like `1e6` (`1.5`, `1e308` and
    numbers above `guard.COUNT_MAX` are refused; typer names the option)."""
    try:
        return guard.parse_count(text, minimum=None)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None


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
    help="Show progress on stderr: a bar on a terminal; in a log (a file, a pipe), a line "
         "every 15 s ($TUMBLER_ODE_PROGRESS_S) with done/total, rate and time left.")]
AllowLargeOpt = Annotated[bool, typer.Option(
    "--allow-large", help="Run work estimated above the budget (12 h at the stated rates) "
    "instead of refusing it (memory that does not fit is refused still).")]


def Count(help: str, *names: str):  # noqa: N802 - reads as an option kind
    """An integer option that also accepts `1e6`-style whole numbers, used as
    `Annotated[int, Count(help)]` (mypy rejects a call as the annotation itself)."""
    return typer.Option(*names, help=help, parser=parse_count)


#: The shell-run options shared by `mix` and `study`: bins and tracers per direction, and
#: the method (a registry name) with its solver and tolerances.
NBinsOpt = Annotated[int, Count("Bins per direction.", "--N")]
MTracersOpt = Annotated[int, Count("Tracers per bin and direction.", "--M")]
MethodOpt = Annotated[str, typer.Option(help="exact | diffrax | scipy (integrated).")]
SolverOpt = Annotated[str | None, typer.Option(help="Solver of an integrated method.")]
RtolOpt = Annotated[float | None, typer.Option(help="rtol of an integrated method.")]
AtolOpt = Annotated[float | None, typer.Option(help="atol of an integrated method.")]

#: The layer depth when none is given.
DEFAULT_EPS = 0.15


class _Group(typer.core.TyperGroup):
    """The app's group, whose `--help` flag defaults to False: typer coerces a flag's value
    unless it is a bool already, and the coercion of the group's unset `--help` (None) builds
    a pydantic adapter, which imports pydantic (~0.1 s, a quarter of every subcommand's
    `--help`). False is what an unset flag means; the help shown is unchanged."""

    def get_help_option(self, ctx):
        opt = super().get_help_option(ctx)
        if opt is not None and opt.default is None:
            opt.default = False
        return opt


app = typer.Typer(
    cls=_Group,
    name="tumbler-ode",
    help="Continuum model of granular flow in a half-full blinking spherical tumbler.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _global_options(
    compile_cache: Annotated[bool, typer.Option(
        "--compile-cache/--no-compile-cache",
        help="Keep compiled programs in the user's cache folder (or "
             "$TUMBLER_ODE_COMPILE_CACHE), so that a second run does not recompile.")] = True,
) -> None:
    """Continuum model of granular flow in a half-full blinking spherical tumbler."""
    d = None
    if compile_cache:
        try:
            d = compilation_cache.enable()
        except OSError as e:  # an unusable cache folder never stops a command
            err(f"tumbler-ode: warning: no compilation cache ({e.filename}: {e.strerror})")
            compilation_cache.disable()
    else:
        compilation_cache.disable()
    # the processes this command starts (the study's dask workers) inherit the choice
    os.environ[compilation_cache.ENV] = str(d) if d is not None else "off"


#: What a command has done so far, for the line printed on an interrupt.
NOTE = {"text": ""}


def note(text: str) -> None:
    NOTE["text"] = text


def err(line: str) -> None:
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


def parse_points(texts, name="--point") -> np.ndarray:
    pts = np.array([parse_point(p) for p in texts], dtype=np.float64).reshape(-1, 3)
    model.check_points(pts, name=name)
    return pts


def parse_depths(eps, eps_z, eps_x) -> tuple[float, float]:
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


def parse_eps(eps) -> float:
    e = DEFAULT_EPS if eps is None else eps
    model.check_eps(e, "--eps")
    return float(e)


def parse_angle(deg: float, name: str) -> float:
    """Check an angle option given in degrees; return it in radians."""
    model.check_theta(deg, name, unit="deg")
    return float(np.deg2rad(deg))


def parse_rbar(rbar: float, eps: float, eps_name: str = "--eps") -> float:
    model.check_scalar(rbar, "--rbar")
    if not (np.isfinite(rbar) and eps < rbar < 1.0):
        raise CLIError(f"--rbar must lie in ({eps_name}, 1) = ({eps:g}, 1), got {rbar!r}")
    return float(rbar)


def solver_opts(method, solver, rtol, atol, methods=("exact", "diffrax", "scipy")) -> dict:
    """The method's options from `--solver`, `--rtol`, `--atol` (the registry's mapping)."""
    # lazy: `--help` and option errors must not import the numerical stack
    from tumbler_ode.methods import method_from_name, method_options

    if method not in methods:
        raise CLIError(f"--method {method!r}: expected one of {list(methods)}")
    for name, v in (("--rtol", rtol), ("--atol", atol)):
        if v is not None:
            model.check_positive(v, name)
    if method_from_name(method).is_exact_map and (solver, rtol, atol) != (None,) * 3:
        raise CLIError("--solver, --rtol and --atol are options of an integrated --method "
                       "(diffrax or scipy), not of 'exact'")
    try:
        opts = method_options(method, solver=solver, rtol=rtol, atol=atol)
        method_from_name(method, **opts)
    except ValueError as e:
        raise CLIError(f"--method {method} --solver/--rtol/--atol: {e}") from None
    return opts


def show_estimate(est: guard.Estimate, option: str = "", allow_large: bool = False,
                  compile_guess_s: float | None = None, **refuse) -> guard.Estimate:
    """Print the estimate (stderr), refuse the work if it does not fit or if it is above
    the budget and `--allow-large` was not given, else print the compilation this command
    line will pay (from the cache's state and its runs measured before; for a command line
    not measured yet, `compile_guess_s`, the command's own measured cold compilation, else
    the stated start-up of its method)."""
    err(est.text())
    est = est.refuse_if_too_big(option, allow_large=allow_large, **refuse)
    guess = guard.OVERHEAD_S.get(est.method, 0.0) if compile_guess_s is None \
        else compile_guess_s
    err(compile_line(guess))
    return est


#: The command line being run (`main` sets it): the key of its measured start-up.
COMMAND = {"key": ""}


def compile_line(guess_s: float) -> str:
    """The estimate's compilation line (`compilation_cache.startup_line`), and whether the
    cache folder holds no program at all yet (then every program is compiled)."""
    line = "  " + compilation_cache.startup_line(COMMAND["key"], guess_s)
    d = compilation_cache.directory()
    if d is not None and not _holds_programs(d):
        line += "; the cache holds no program yet: cold"
    return line


def _holds_programs(d) -> bool:
    try:
        with os.scandir(d) as it:
            return any(e.name != compilation_cache.HISTORY and not e.name.startswith(".")
                       for e in it)
    except OSError:
        return False



def parse_floats(text: str | None, name: str) -> list[float] | None:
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
