"""Benchmark: how fast the command line starts (`tumbler-ode --help`, each subcommand's
`--help`) and what `import tumbler_ode` costs, against Python's own start-up.

Each command runs in a fresh process, `repeats` times; the minimum and the median wall
time are kept, with the child's CPU time. The baseline is `python -c pass` measured in the
same run (the ratio says what the package adds to Python's start-up), and `import jax` is
measured beside it (what every `--help` paid while the package imported JAX eagerly). In a
fresh process after `import tumbler_ode` and after `--help`, it also lists which heavy
modules were imported (none should be). The machine's load is recorded.

Checks: `help_under_0.5_s` (the MEDIAN wall time of `--help` and of every subcommand's
help is under 0.5 s: the target of the issue that asked for a quick command line),
`import_without_jax` (nothing heavy is imported by `import tumbler_ode`, by `--help` or by
a subcommand's help; pydantic counts as heavy here: typer needs it to coerce option values,
never to print help).

Why the median and not the minimum: the target is what a user waits, and a user does not
get the best of seven tries. The minimum says what the code costs on an undisturbed core
(it is kept in the JSON and is the number to compare two versions of the code with), but
a help that passes on its minimum can still take longer than the target on most runs: on
an idle machine the minimum and the median of `mix --help` differed by 0.12 s (0.46 s and
0.58 s). The median of 7 runs is still robust to one or two runs slowed by another
process, so the check fails for the code and for a loaded machine, not for one hiccup;
the load before and after is recorded to tell which.

Usage: `python validation/bench_import.py [--quick | --full] [--out validation/results]
[--repeats K]` (writes `OUT/bench_import.json`)
"""

from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import harness as V  # the validation folder is on sys.path

#: Full mode: 7 repeats of each command; quick: 3.
FULL = dict(repeats=7)
QUICK = dict(repeats=3)
LIMIT_S = 0.5
HEAVY = ("jax", "jaxlib", "numpy", "scipy", "matplotlib", "dask", "distributed", "zarr",
         "xarray", "pandas", "equinox", "diffrax", "pydantic")



def _env() -> dict:
    root = str(V.VALIDATION_DIR.parent)
    return dict(os.environ, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _time(argv: list[str], repeats: int) -> dict:
    walls, cpus = [], []
    for _ in range(repeats):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        p = subprocess.run(argv, capture_output=True, text=True, env=_env(),
                           cwd=V.VALIDATION_DIR.parent)
        walls.append(time.perf_counter() - t0)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
        if p.returncode != 0:
            raise RuntimeError(f"{' '.join(argv[1:])} failed ({p.returncode}): "
                               + (p.stderr.strip().splitlines() or ["?"])[-1])
    return dict(wall_min_s=min(walls), wall_median_s=statistics.median(walls),
                cpu_median_s=statistics.median(cpus))


def _subcommands() -> list[str]:
    code = ("import typer.main; from tumbler_ode.cli import app; "
            "print(' '.join(sorted(typer.main.get_command(app).commands)))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=_env(), cwd=V.VALIDATION_DIR.parent, check=True)
    return p.stdout.split()


def _heavy_after(code: str) -> list[str]:
    probe = code + f"\nimport sys; print(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    p = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                       env=_env(), cwd=V.VALIDATION_DIR.parent, check=True)
    return p.stdout.split()


def run(mode: str, out: Path, **options) -> dict:
    """Time the commands; write `out/bench_import.json` and return the table and checks."""
    s = V.settings(mode, FULL, QUICK, options)
    repeats = int(s.repeats)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    py, cli = [sys.executable], [sys.executable, "-m", "tumbler_ode.cli"]
    load0 = os.getloadavg()
    commands = {"python -c pass": py + ["-c", "pass"],
                "import tumbler_ode": py + ["-c", "import tumbler_ode"],
                "import jax": py + ["-c", "import jax"],
                "tumbler-ode --help": cli + ["--help"]}
    for name in _subcommands():
        commands[f"tumbler-ode {name} --help"] = cli + [name, "--help"]
    rows = []
    for label, argv in commands.items():
        rows.append(dict(command=label, **_time(argv, repeats)))
        print(f"{label:>36}: {rows[-1]['wall_min_s']:.3f} s min, "
              f"{rows[-1]['wall_median_s']:.3f} s median, cpu {rows[-1]['cpu_median_s']:.3f} s")
    base = rows[0]["wall_min_s"]
    for r in rows:
        r["wall_ratio_to_python"] = r["wall_min_s"] / base
    helps = [r for r in rows if r["command"].endswith("--help")]
    heavy = {"import tumbler_ode": _heavy_after("import tumbler_ode")}
    for sub in ([], ["mix"]):  # the group's help, and a subcommand's (parses the group)
        heavy[" ".join(["tumbler-ode", *sub, "--help"])] = _heavy_after(
            "import contextlib, io\nfrom tumbler_ode.cli import main\n"
            f"with contextlib.redirect_stdout(io.StringIO()): main({sub + ['--help']!r})")
    res = dict(
        rows=rows, repeats=repeats, limit_s=LIMIT_S, heavy_modules_imported=heavy,
        slowest_help=max(helps, key=lambda r: r["wall_median_s"]),
        check_statistic="wall_median_s",
        checks={"help_under_0.5_s": all(r["wall_median_s"] < LIMIT_S for r in helps),
                "import_without_jax": not any(heavy.values())},
        load_before=load0, load_after=os.getloadavg(), cpu_count=os.cpu_count(),
        machine=platform.machine(), python=platform.python_version(), mode=mode)
    (out / "bench_import.json").write_text(json.dumps(res, indent=1) + "\n")
    print(f"slowest help (median): {res['slowest_help']['command']} "
          f"{res['slowest_help']['wall_median_s']:.3f} s; heavy modules {heavy}; checks "
          f"{res['checks']}; load before {load0}, after {res['load_after']}")
    return res


def main(argv=None) -> int:
    """`python validation/bench_import.py [--quick | --full] [--out DIR] [--repeats K]`
    (default `--out`: `validation/results/`)."""
    ap = V.parser(__doc__)
    ap.add_argument("--repeats", type=int, help="repeats of each command (default 7)")
    return V.run_main(ap, run, argv, exit_on_checks=True)


if __name__ == "__main__":
    sys.exit(main())
