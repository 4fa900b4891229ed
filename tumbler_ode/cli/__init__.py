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

Long commands show progress on stderr (off with `--no-progress`): a tqdm bar on a
terminal, else a line every ~15 s with done/total, the measured rate and the time left
(`tumbler_ode.progress`). One module per command group (`maps`, `study`, `mix`, `dynamics`,
`scenes`, `compare`, `validate`) registers its commands on the app of `_common`, over
public functions of the library; the CLI holds no physics.
"""

from __future__ import annotations

import copy
import errno
import json
import os
import sys
import time

import typer
import typer.main

from tumbler_ode import compilation_cache, guard

try:  # typer >= 0.26 vendors click as typer._click
    from typer._click import exceptions as _click_exc
except ImportError:  # pragma: no cover - older typer uses click itself
    import click.exceptions as _click_exc  # type: ignore[no-redef]  # old typer: click

from tumbler_ode.cli import compare, dynamics, maps, mix, orbits, scenes, study, validate  # noqa: F401,E402
from tumbler_ode.cli._common import COMMAND as _COMMAND  # noqa: E402
from tumbler_ode.cli._common import NOTE as _NOTE  # noqa: E402
from tumbler_ode.cli._common import CLIError, app  # noqa: F401,E402
from tumbler_ode.cli._common import err as _err  # noqa: E402

_EXITS = tuple({typer.Exit, *(getattr(m, "Exit", typer.Exit) for m in (_click_exc,))})
_ABORTS = tuple({typer.Abort, *(getattr(m, "Abort", typer.Abort) for m in (_click_exc,))})


def _invoke(args: list[str]):
    cmd = typer.main.get_command(_app_for(args))
    with cmd.make_context("tumbler-ode", list(args)) as ctx:
        return cmd.invoke(ctx)


def _app_for(args: list[str]):
    """The app to build for `args`: when they name one command (after the group's flags),
    a copy of the app with only that command registered. typer builds every command's
    options (their annotations read, their click parameters made) to run any one of them:
    ~0.05 s of a subcommand's `--help` for the 15 commands, against ~0.004 s for one. The
    group itself (options, callback, usage line) is the same; anything else (no command,
    `--help` of the group, an unknown name, which click answers with its suggestions)
    gets the whole app."""
    name = next((a for a in args if not a.startswith("-")), None)
    if name is None:
        return app
    mine = [c for c in app.registered_commands
            if (c.name or typer.main.get_command_name(getattr(c.callback, "__name__", "")))
            == name]
    if len(mine) != 1:
        return app
    one = copy.copy(app)
    one.registered_commands = mine
    return one


def _one_line(text) -> str:
    return " ".join(str(text).split())


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `tumbler-ode` console script; returns the exit code.

    SIGINT and SIGTERM are turned into `guard.Interrupted` while the command runs, so that
    it cleans up and the exit code says what happened (130, 143)."""
    args = sys.argv[1:] if argv is None else list(argv)
    _NOTE["text"] = ""
    _COMMAND["key"] = _command_key(args)
    started = time.perf_counter()
    cache_env = os.environ.get("TUMBLER_ODE_COMPILE_CACHE")   # the command sets it for its
    try:                                                       # children; restored after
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
    finally:
        _write_compile_stats()
        if cache_env is None:
            os.environ.pop("TUMBLER_ODE_COMPILE_CACHE", None)
        else:
            os.environ["TUMBLER_ODE_COMPILE_CACHE"] = cache_env
    if not (isinstance(rv, int) and not isinstance(rv, bool)):
        rv = 0
    if rv == 0:
        _record_startup(time.perf_counter() - started)
    return rv


#: Options that name where output goes: left out of a command line's key, so that a run
#: into another folder finds the start-up measured for the same work.
_OUTPUT_OPTIONS = ("--out", "--json", "--csv")


def _command_key(args: list[str]) -> str:
    """The command line as the key of its measured start-up: progress flags and output
    paths left out (they do not change what is compiled)."""
    key, skip = [], False
    for a in args:
        if skip:
            skip = False
        elif a in _OUTPUT_OPTIONS:
            skip = True
        elif a in ("--progress", "--no-progress") or a.startswith(
                tuple(o + "=" for o in _OUTPUT_OPTIONS)):
            continue
        else:
            key.append(a)
    return " ".join(key)


def _record_startup(wall_s: float) -> None:
    """Store what this command line paid for compilation (`compilation_cache.record_run`),
    for the estimate of its next run; only if JAX ran."""
    if "jax" not in sys.modules:
        return
    compilation_cache.record_run(_COMMAND["key"], wall_s)


def _write_compile_stats() -> None:
    """With `$TUMBLER_ODE_COMPILE_STATS` naming a file, write this process's compilation
    counts there as JSON (`compilation_cache.stats()`; used by `validation/bench_compile.py`)."""
    path = os.environ.get("TUMBLER_ODE_COMPILE_STATS")
    if not path:
        return
    try:
        with open(path, "w") as f:
            json.dump(compilation_cache.stats(), f)
    except OSError as e:
        _err(f"tumbler-ode: warning: compile stats not written ({path}: {e.strerror})")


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


def console() -> None:  # pragma: no cover
    _exit(main())


if __name__ == "__main__":  # pragma: no cover
    _exit(main())
