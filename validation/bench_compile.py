"""Benchmark: what the persistent compilation cache saves a second `tumbler-ode run`.

Runs the same scene three times, each in a fresh process (`tumbler-ode run SCENE`):

1. `--no-compile-cache`: every program compiled (the baseline);
2. the cache on, in an empty folder (cold: every program compiled and written);
3. the cache on again, same folder (warm: every program read back).

For each run: the wall time of the process, the number of programs XLA compiled or read
(`tumbler_ode.compilation_cache.stats()`, written by the CLI to
`$TUMBLER_ODE_COMPILE_STATS`), cache hits and misses and the seconds spent on them. It
checks that the three runs wrote byte-identical `intensity.csv` and `poincare.npz` (a read
executable is the compiled program) and that the warm run compiled nothing (0 misses).
Ratios are against the baseline of the same invocation; the machine's load is recorded.

Usage: `python validation/bench_compile.py [--quick | --full] [--out validation/results]
[--scene scenes/fig2b.toml] [--repeats 3]` (writes `OUT/bench_compile.json`)
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import harness as V  # the validation folder is on sys.path

COMPARED = ("intensity.csv", "poincare.npz")
#: Full mode: the committed numbers (3 repeats, minimum wall kept); quick: one repeat.
FULL = dict(scene="scenes/fig2b.toml", repeats=3)
QUICK = dict(repeats=1)


def _digest(folder: Path) -> dict:
    out = {}
    for name in COMPARED:
        hits = sorted(folder.rglob(name))
        out[name] = hashlib.sha256(hits[0].read_bytes()).hexdigest() if hits else None
    return out


def _one(scene: str, out: Path, cache: Path | None, tag: str) -> dict:
    stats = out / f"stats_{tag}.json"
    env = dict(os.environ, TUMBLER_ODE_COMPILE_STATS=str(stats))
    argv = [sys.executable, "-m", "tumbler_ode.cli"]
    if cache is None:
        argv.append("--no-compile-cache")
        env.pop("TUMBLER_ODE_COMPILE_CACHE", None)
    else:
        env["TUMBLER_ODE_COMPILE_CACHE"] = str(cache)
    argv += ["run", scene, "--out", str(out / tag), "--no-progress"]
    t0 = time.perf_counter()
    p = subprocess.run(argv, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{tag}: tumbler-ode run failed ({p.returncode}): "
                           + (p.stderr.strip().splitlines() or ["?"])[-1])
    st = json.loads(stats.read_text())
    st.pop("dir", None)
    return dict(run=tag, wall_s=wall, **st, outputs=_digest(out / tag))


def run(mode: str, out: Path, **options) -> dict:
    """Run the three configurations (`repeats` times each; quick: 1, full: 3, the minimum
    wall time kept); write `out/bench_compile.json` and return the table with its checks."""
    s = V.settings(mode, FULL, QUICK, options)
    scene, repeats = s.scene, int(s.repeats)
    if not Path(scene).exists():            # relative to the repository, from anywhere
        scene = str(V.VALIDATION_DIR.parent / scene)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        work = Path(tmp)
        for rep in V.sweep(range(repeats), "bench_compile: repeats", unit="repeat"):
            cache = work / f"cache{rep}"
            for tag, c in (("no_cache", None), ("cold", cache), ("warm", cache)):
                r = _one(scene, work, c, f"{tag}_{rep}")
                r["run"] = tag
                if tag not in rows or r["wall_s"] < rows[tag]["wall_s"]:
                    rows[tag] = r
                shutil.rmtree(work / f"{tag}_{rep}")
        size = sum(f.stat().st_size for f in (work / "cache0").rglob("*") if f.is_file())
        entries = sum(1 for f in (work / "cache0").iterdir())
    base = rows["no_cache"]["wall_s"]
    for r in rows.values():
        r["wall_ratio_to_no_cache"] = r["wall_s"] / base
    same = len({json.dumps(r["outputs"], sort_keys=True) for r in rows.values()}) == 1
    res = dict(
        scene=scene, repeats=repeats, rows=list(rows.values()),
        cache_entries=entries, cache_bytes=size,
        checks=dict(outputs_identical=same, warm_compiles_nothing=rows["warm"]["misses"] == 0
                    and rows["warm"]["hits"] > 0),
        **V.machine_info(load0), mode=mode)
    (out / "bench_compile.json").write_text(json.dumps(res, indent=1) + "\n")
    for r in res["rows"]:
        print(f"{r['run']:>8}: {r['wall_s']:6.1f} s wall ({r['wall_ratio_to_no_cache']:.2f}x), "
              f"{r['compiles']} programs in {r['compile_s']:.1f} s, hits {r['hits']}, "
              f"misses {r['misses']}")
    print(f"cache: {res['cache_entries']} entries, {res['cache_bytes'] / 1e6:.1f} MB; checks "
          f"{res['checks']}; load before {res['load_before']}, after {res['load_after']}")
    return res


def main(argv=None) -> int:
    """`python validation/bench_compile.py [--quick | --full] [--out DIR] [--scene FILE]
    [--repeats K]` (default `--out`: `validation/results/`)."""
    ap = V.parser(__doc__)
    ap.add_argument("--scene", help=f"the scene (default {FULL['scene']})")
    ap.add_argument("--repeats", type=int, help="repeats of each configuration (default 3)")
    return V.run_main(ap, run, argv, exit_on_checks=True)


if __name__ == "__main__":
    sys.exit(main())
