"""The orbit search's estimate states the compilation it will pay: for a command line not
run before, the search's own measured cold start-up (per period searched, not the exact
map's generic 3 s), and whether the cache folder holds no program at all yet."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CODE = """
import contextlib, io, json, sys
from pathlib import Path
from tumbler_ode.analysis import periodic_orbits as po
from tumbler_ode.cli import main
from tumbler_ode.cli._common import CLIError


def stop(*a, **k):  # the estimate is printed before the search: stop there
    raise CLIError("stopped before the search")


po.periodic_orbits = stop
out = []
for args in (["orbits"], ["orbits", "--max-period", "3"], "program", ["orbits"]):
    if args == "program":  # the cache now holds a compiled program
        (Path(sys.argv[1]) / "jit_search-0123").write_text("x")
        continue
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(args)
    out.append([rc, [ln for ln in err.getvalue().splitlines() if "compilation:" in ln]])
print(json.dumps(out))
"""


def test_the_orbit_search_states_its_compilation_and_an_empty_cache(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TUMBLER_ODE_COMPILE_CACHE": str(cache)}
    r = subprocess.run([sys.executable, "-c", _CODE, str(cache)], capture_output=True,
                       text=True, env=env, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    (rc1, l1), (rc3, l3), (rc_w, l_w) = json.loads(r.stdout.strip().splitlines()[-1])
    assert rc1 == rc3 == rc_w == 2  # stopped after the estimate
    assert len(l1) == len(l3) == len(l_w) == 1
    assert "not measured for this command line yet" in l1[0]
    # the search's own measured cold compilation (11.2 s + 2.1 s a period; periods 1..2
    # by default), not the exact map's 3 s
    assert "stated guess ~15 s" in l1[0] and "stated guess ~18 s" in l3[0]
    assert l1[0].endswith("the cache holds no program yet: cold")
    assert "holds no program" not in l_w[0]  # a program in the cache: not said to be empty
