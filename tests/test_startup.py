"""A quick command line: `import tumbler_ode` and every `--help` import no JAX (nor the rest
of the numerical stack), and float64 is still enabled before any JAX computation.

Timings are measured by `validation/bench_import.py`; these tests check what the timings
rest on, deterministically, each in a fresh interpreter (this test process has JAX loaded).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("jax", "jaxlib", "numpy", "scipy", "matplotlib", "dask", "distributed", "zarr",
         "xarray", "pandas", "equinox", "diffrax")


def _fresh(code: str, **env) -> str:
    e = {**os.environ, "PYTHONPATH": str(ROOT), **env}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e,
                       cwd=ROOT, check=False, timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip().splitlines()[-1]


def test_import_and_every_help_load_nothing_heavy():
    code = f"""
import contextlib, io, json, sys
heavy = {HEAVY!r}
import tumbler_ode
out = {{"import": [m for m in heavy if m in sys.modules]}}
from tumbler_ode.cli import main, app
import typer.main
names = sorted(typer.main.get_command(app).commands)
for n in [None] + names:
    with contextlib.redirect_stdout(io.StringIO()) as buf:
        rc = main(["--help"] if n is None else [n, "--help"])
    out[n or "--help"] = (rc, len(buf.getvalue()), [m for m in heavy if m in sys.modules])
print(json.dumps(out))
"""
    out = json.loads(_fresh(code))
    assert out.pop("import") == []
    assert len(out) >= 10 and {"--help", "study", "orbits", "mix", "run"} <= set(out)
    for name, (rc, size, loaded) in out.items():
        assert rc == 0 and size > 200, (name, rc, size)
        assert loaded == [], f"{name} --help imported {loaded}"


@pytest.mark.slow
def test_the_check_sees_an_eager_import():
    """The check above can fail: a command path that touches the model imports JAX."""
    code = """
import sys
from tumbler_ode.cli import _common
_common.model.check_eps(0.1, "--eps")
print("jax" in sys.modules)
"""
    assert _fresh(code) == "True"


def test_float64_and_the_cache_are_set_when_jax_is_imported(tmp_path):
    """`import tumbler_ode` before `import jax` (and with `JAX_ENABLE_X64=0` in the
    environment): JAX computes in float64, and `$TUMBLER_ODE_COMPILE_CACHE` is honoured as
    before, at JAX's import instead of the package's. After `import jax`: float64 too."""
    after = ("import sys, tumbler_ode; assert 'jax' not in sys.modules\n"
             "import jax, jax.numpy as jnp\n"
             "print(jnp.ones(2).dtype, jnp.arange(3.0).dtype,\n"
             "      jax.config.jax_compilation_cache_dir)")
    got = _fresh(after, JAX_ENABLE_X64="0", TUMBLER_ODE_COMPILE_CACHE=str(tmp_path / "a"))
    assert got.split() == ["float64", "float64", str(tmp_path / "a")]
    before = "import jax, tumbler_ode, jax.numpy as jnp; print(jnp.ones(2).dtype)"
    assert _fresh(before, JAX_ENABLE_X64="0") == "float64"


@pytest.mark.slow
def test_enable_before_jax_is_applied_at_its_import(tmp_path):
    """`compilation_cache.enable()` called before JAX is imported takes effect then."""
    call = ("from tumbler_ode import compilation_cache as cc\n"
            f"d = cc.enable({str(tmp_path / 'b')!r})\n"
            "import jax; print(jax.config.jax_compilation_cache_dir == str(d), "
            "jax.config.jax_enable_compilation_cache)")
    env = {k: v for k, v in os.environ.items() if k != "TUMBLER_ODE_COMPILE_CACHE"}
    r = subprocess.run([sys.executable, "-c", call], capture_output=True, text=True,
                       env={**env, "PYTHONPATH": str(ROOT)}, cwd=ROOT, timeout=300, check=True)
    assert r.stdout.split() == ["True", "True"]


def test_estimate_says_what_compilation_costs_and_whether_the_cache_is_warm(tmp_path,
                                                                             monkeypatch):
    """`record_run` stores a command line's cold and warm runs in the cache folder;
    `startup_line` quotes them, cold when a program the cold run wrote is missing, warm
    when all are there; unmeasured command lines and a cache that is off say so."""
    from tumbler_ode import compilation_cache as cc

    monkeypatch.setitem(cc._STATE, "dir", tmp_path)
    monkeypatch.setitem(cc._STATE, "entries_at_start", set())
    cold = dict(compiles=3, compile_s=21.0, hits=0, misses=3, saved_s=0.0, dir=str(tmp_path))
    monkeypatch.setattr(cc, "stats", lambda: cold)
    assert "not measured for this command line" in cc.startup_line("orbits a", 3.0)
    for name in ("p1-cache", "p2-cache", "p3-cache"):
        (tmp_path / name).write_text("x")
    cc.record_run("orbits a", 24.0)
    line = cc.startup_line("orbits a", 3.0)
    assert "cache warm (3 programs" in line and "24 s in all" in line and "21 s" in line
    (tmp_path / "p2-cache").unlink()
    line = cc.startup_line("orbits a", 3.0)
    assert "cache cold" in line and "compiled 3 programs in 21 s, 24 s in all" in line
    (tmp_path / "p2-cache").write_text("x")
    warm = dict(cold, compile_s=0.4, hits=3, misses=0)
    monkeypatch.setattr(cc, "stats", lambda: warm)
    cc.record_run("orbits a", 11.9)
    assert "the last warm run took 12 s in all (0.4 s reading" in cc.startup_line("orbits a", 3)
    assert "not measured" in cc.startup_line("orbits b", 3.0)
    monkeypatch.setitem(cc._STATE, "dir", None)
    assert "cache off" in cc.startup_line("orbits a", 3.0)


def test_command_key_leaves_out_output_paths_and_progress():
    from tumbler_ode.cli import _command_key

    a = _command_key(["run", "scenes/fig2b.toml", "--out", "out1/", "--no-progress"])
    b = _command_key(["run", "scenes/fig2b.toml", "--out=out2/"])
    assert a == b == "run scenes/fig2b.toml"
    assert _command_key(["orbits", "--json", "o.json", "--seeds", "16"]) == "orbits --seeds 16"
