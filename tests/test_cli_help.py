"""A subcommand's `--help` is quick: it imports nothing it does not show (pydantic, which
typer uses to coerce option values, is not needed to print help), and the help text is
the one typer prints with its own group class."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CODE = """
import contextlib, io, json, sys
import typer.core
from tumbler_ode.cli import main, app
if {typer_group}:
    app.info.cls = typer.core.TyperGroup  # typer's own group: the unset --help is coerced
with contextlib.redirect_stdout(io.StringIO()) as buf:
    rc = main(["mix", "--help"])
print(json.dumps([rc, buf.getvalue(), "pydantic" in sys.modules]))
"""


def _help(typer_group: bool) -> tuple[int, str, bool]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "100", "TERM": "dumb"}
    r = subprocess.run([sys.executable, "-c", _CODE.format(typer_group=typer_group)],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    rc, text, pydantic = json.loads(r.stdout.strip().splitlines()[-1])
    return rc, text, pydantic


def test_subcommand_help_imports_no_pydantic_and_reads_the_same():
    rc, text, pydantic = _help(typer_group=False)
    assert rc == 0 and "Usage: tumbler-ode mix [OPTIONS]" in text and "--rbar" in text
    assert not pydantic, "mix --help imported pydantic"
    # the check can fail: typer's own group class coerces the group's unset --help flag
    # through a pydantic adapter; the help it prints is the same text
    rc0, text0, pydantic0 = _help(typer_group=True)
    assert rc0 == 0 and pydantic0
    assert text0 == text


def test_the_group_options_still_apply_to_a_command():
    """`--no-compile-cache` before a command still reaches the group's callback (the group's
    options are parsed as before; only its unset `--help` flag defaults to False)."""
    code = ("import contextlib, io, json\nfrom tumbler_ode import compilation_cache as cc\n"
            "from tumbler_ode.cli import main\ncalls = []\n"
            "cc.disable = lambda: calls.append('disable')\n"
            "cc.enable = lambda *a: calls.append('enable')\n"
            "with contextlib.redirect_stdout(io.StringIO()) as buf:\n"
            "    rc = [main(['--no-compile-cache', 'mix', '--help']),\n"
            "          main(['mix', '--help'])]\n"
            "print(json.dumps([rc, calls, buf.getvalue().count('Usage: tumbler-ode mix')]))\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1]) == [[0, 0], ["disable", "enable"], 2]


def test_only_the_command_asked_for_is_built(capsys):
    """`tumbler-ode mix ...` builds the group with `mix` alone (typer reads every command's
    options to build the tree); anything else gets the whole app."""
    import typer.main

    from tumbler_ode import cli

    def built(args):
        return sorted(typer.main.get_command(cli._app_for(args)).commands)

    everything = built(["--help"])
    assert len(everything) >= 10 and "mix" in everything
    assert built(["mix", "--help"]) == ["mix"]
    assert built(["--no-compile-cache", "periodic-points", "--period", "2"]) == [
        "periodic-points"]
    assert built([]) == built(["mixx"]) == everything
    assert cli.main(["mixx"]) == 2  # click's suggestion needs the whole tree
    assert "Did you mean 'mix'?" in capsys.readouterr().err
