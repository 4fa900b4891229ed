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

Usage: `python validation/bench_compile.py [--scene scenes/fig2b.toml] [--repeats 1]
[--json validation/results/bench_compile.json]`
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax

import tumbler_ode

DEFAULT_SCENE = "scenes/fig2b.toml"
COMPARED = ("intensity.csv", "poincare.npz")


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


def run(mode: str, out: Path, scene: str = DEFAULT_SCENE, repeats: int | None = None) -> dict:
    """Run the three configurations (`repeats` times each; quick: 1, full: 3, the minimum
    wall time kept) and return the table with its checks."""
    repeats = repeats or (1 if mode == "quick" else 3)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        work = Path(tmp)
        for rep in range(repeats):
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
        load_before=load0, load_after=os.getloadavg(), cpu_count=os.cpu_count(),
        machine=platform.machine(),
        versions=dict(tumbler_ode=tumbler_ode.__version__, jax=jax.__version__))
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=DEFAULT_SCENE)
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default=str(Path(__file__).parent / "results" /
                                          "bench_compile.json"))
    a = ap.parse_args(argv)
    res = run("quick" if a.quick else "full", Path(a.json).parent, a.scene, a.repeats)
    for r in res["rows"]:
        print(f"{r['run']:>8}: {r['wall_s']:6.1f} s wall ({r['wall_ratio_to_no_cache']:.2f}x), "
              f"{r['compiles']} programs in {r['compile_s']:.1f} s, hits {r['hits']}, "
              f"misses {r['misses']}")
    print(f"cache: {res['cache_entries']} entries, {res['cache_bytes'] / 1e6:.1f} MB; checks "
          f"{res['checks']}; load before {res['load_before']}, after {res['load_after']}")
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    return 0 if all(res["checks"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
