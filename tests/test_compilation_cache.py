"""The persistent compilation cache of the command line (`tumbler_ode.compilation_cache`).

A second process running the same command reads every compiled program from the cache
(0 misses) and prints byte-identical numbers; `--no-compile-cache` and
`TUMBLER_ODE_COMPILE_CACHE=0` write nothing; an unusable cache folder is a one-line warning,
never a failed command."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from tumbler_ode.compilation_cache import HISTORY

ARGS = ["map", "--point", "0.3,-0.2,0.4", "--theta-z-deg", "45", "--theta-x-deg", "65",
        "--eps", "0.15", "--periods", "3"]


def _cli(tmp_path, args, cache=None, tag="run"):
    stats = tmp_path / f"{tag}.json"
    env = dict(os.environ, TUMBLER_ODE_COMPILE_STATS=str(stats))
    env.pop("TUMBLER_ODE_COMPILE_CACHE", None)
    if cache is not None:
        env["TUMBLER_ODE_COMPILE_CACHE"] = str(cache)
    p = subprocess.run([sys.executable, "-m", "tumbler_ode.cli", *args], env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    return p, json.loads(stats.read_text())


def test_second_run_reads_every_program_and_prints_the_same(tmp_path):
    cache = tmp_path / "cache"
    p1, s1 = _cli(tmp_path, ARGS, cache, "first")
    assert s1["dir"] == str(cache) and s1["misses"] >= 1 and s1["hits"] == 0
    entries = sorted(f.name for f in cache.iterdir())
    programs = [e for e in entries if e != HISTORY]      # (the command's measured start-up)
    assert len(programs) == s1["misses"]                 # every compiled program written
    assert HISTORY in entries
    p2, s2 = _cli(tmp_path, ARGS, cache, "second")
    assert s2["misses"] == 0 and s2["hits"] == s1["misses"]   # nothing recompiled
    assert p2.stdout == p1.stdout                        # the same numbers, to the digit
    p3, s3 = _cli(tmp_path, ["--no-compile-cache", *ARGS], cache, "off")
    assert s3["dir"] is None and s3["hits"] == s3["misses"] == 0
    assert p3.stdout == p1.stdout
    assert sorted(f.name for f in cache.iterdir()) == entries


def test_environment_turns_it_off(tmp_path):
    _, s = _cli(tmp_path, ARGS, "off")       # "0", "off", "false", "no": one code path
    assert s["dir"] is None and s["hits"] == s["misses"] == 0
    assert not (tmp_path / "off").exists()


def test_unusable_cache_folder_is_a_warning_not_a_failure(tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("not a folder")
    p, s = _cli(tmp_path, ARGS, blocker / "cache")
    assert s["dir"] is None
    warn = [ln for ln in p.stderr.splitlines() if "compilation cache" in ln]
    assert len(warn) == 1 and warn[0].startswith("tumbler-ode: warning:")
    assert "Traceback" not in p.stderr
