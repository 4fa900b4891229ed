"""The performance table of `validation/README.md`, generated from the benchmarks' JSON.

Every row is a ratio to a baseline measured in the same run of the same benchmark (so the
machine's load, recorded beside it, cancels as far as it can):

- `bench_exact.json`: the exact map (fast math, the study kernels' structure-of-arrays path
  and `period_map` on `(n, 3)`) against the plain NumPy closed form, and fast against libm;
- `study/bench_study.json`, `study/bench_study_paper.json`: the study's compute phase (2
  workers pinned to a core each, the default; an 80-run sweep, and the paper's whole 4,500-run
  study) against the exact map on all the tracers of one task, wall and per CPU second;
- `bench_workers.json`: the study's local workers as they are (pinned to their cores, no
  `MALLOC_TRIM_THRESHOLD_`) against the workers before (unpinned, dask's trim setting);
- `bench_integrate.json`: diffrax with events, per trajectory (one rotation), at rtol 1e-8
  and 1e-12 against scipy's DOP853 at the same tolerances;
- `bench_compile.json`: a second `tumbler-ode run` of a scene with the compilation cache
  against the same run without it;
- `bench_closure.json`: the exact map in a `jax.jit` that closes over the protocol against
  the same map with the protocol passed as an argument;
- `bench_pwi.json`: the cut-and-shuffle map (`pwi.period_map`'s compiled loop on one thread,
  and with the distance to the cutting lines tracked) against a NumPy loop and C loops of
  the same formulas built by the benchmark (one thread against one thread), `pwi.period_map`
  on two threads against the C loop on two OpenMP threads, and the time to `Phi` at (57,
  57), `N = 500`.

`python validation/perf_table.py` prints the table; `--write` puts it into
`validation/README.md` between the `perf-table` markers (`tests/test_validation.py` checks
that the committed README holds the table of the committed JSON).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

BEGIN, END = "<!-- perf-table:begin -->", "<!-- perf-table:end -->"


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def _load_text(load) -> str:
    if not load:
        return "?"
    vals = [float(v) for v in (load if isinstance(load, (list, tuple)) else [load])]
    return "-".join(f"{v:.1f}" for v in (min(vals), max(vals))) if len(vals) > 1 else \
        f"{vals[0]:.1f}"


def _with_steal(load: str, d: dict) -> str:
    """The load text, with the benchmark's recorded hypervisor steal beside it."""
    steal = d.get("steal_fraction")
    return load if steal is None else f"{load}, steal {100 * steal:.0f}%"


def _rows_exact(d: dict) -> list[list[str]]:
    load = _load_text(d.get("load_during_timing") or [d.get("load_avg_before", [0])[0]])
    src = "`results/bench_exact.json`"
    return [
        ["exact map, fast math, structure of arrays (the study's path)",
         f"{d['components_maps_per_s']:.3g} maps/s", "NumPy closed form",
         f"{d['ratio_components_vs_numpy']:.2f}x", load, src],
        ["exact map, fast math, `period_map` on `(n, 3)`", f"{d['period_map_maps_per_s']:.3g} "
         "maps/s", "NumPy closed form", f"{d['ratio_period_map_vs_numpy']:.2f}x", load, src],
        ["exact map, fast math against libm", f"{d['components_maps_per_s']:.3g} maps/s",
         f"libm math ({d['libm_components_maps_per_s']:.3g} maps/s)",
         f"{d['ratio_fast_vs_libm']:.2f}x", load, src],
    ]


def _rows_study(d: dict, paper: bool = False) -> list[list[str]]:
    two = d["2 workers x 1 thread"]
    prof = d["profile_one_task"]
    load = _with_steal(_load_text([d["loadavg_start"], d["loadavg_end"]]), d)
    base = d.get("map_maps_per_s_baseline", prof["map_maps_per_s"])
    src = "`study/bench_study_paper.json`" if paper else "`study/bench_study.json`"
    what = (f"the paper's study, all {d['sweep']['runs']:,} runs" if paper else
            f"study, {d['sweep']['runs']} runs")
    ratio = f"{two['study_compute_over_exact_map_wall']:.2f}x"
    base_text = f"{base:.3g} maps/s"
    if "map_maps_per_s_end" in d:
        # the map measured at the start and at the end: the ratio is against their mean;
        # the conservative one against the faster of the two is given beside it
        lo, hi = sorted((prof["map_maps_per_s"], d["map_maps_per_s_end"]))
        base_text = f"mean of {lo:.3g} and {hi:.3g} maps/s, start and end"
        ratio += f" ({two['maps_per_s'] / hi:.2f}x against the faster)"
    rows = [[f"{what}, compute phase, 2 workers (wall; {two['compute_s']:.0f} s)",
             f"{two['maps_per_s']:.3g} maps/s",
             f"exact map on one task's {prof['tracers']:,} tracers ({base_text})",
             ratio, load, src]]
    if not paper:
        rows.append(["study kernel (map + binning + I(n)), one task, per CPU second",
                     f"{prof['kernel_maps_per_cpu_s']:.3g} maps/CPU-s",
                     f"exact map alone ({prof['map_maps_per_cpu_s']:.3g} maps/CPU-s)",
                     f"{prof['kernel_over_map']:.2f}x", load, src])
    return rows


def _rows_integrate(d: dict) -> list[list[str]]:
    rows = d["rows"]
    src = "`results/bench_integrate.json`"
    load = _load_text((d.get("machine") or {}).get("load_average", [None])[:1] or None)

    def find(backend, solver, rtol, events=True):
        for r in rows:
            if (r["backend"], r["solver"], r["rtol"], r["events"]) == (backend, solver, rtol,
                                                                         events):
                return r
        return None

    out = []
    for rtol in (1e-8, 1e-12):
        sp = find("scipy", "DOP853", rtol)
        for solver in ("tsit5", "dopri8"):
            r = find("diffrax", solver, rtol)
            if r is None or sp is None:
                continue
            out.append([f"diffrax {solver.capitalize()} with events, rtol {rtol:.0e}, per "
                        "trajectory", f"{1e6 * r['wall_per_point']:.0f} us",
                        f"scipy DOP853, same rtol ({1e3 * sp['wall_per_point']:.1f} ms)",
                        f"{sp['wall_per_point'] / r['wall_per_point']:.0f}x", load, src])
    return out


def _rows_workers(d: dict) -> list[list[str]]:
    s = d["summary"]
    new, old = s["pinned=True, trim_set=False"], s["pinned=False, trim_set=True"]
    load = _with_steal(_load_text([d["load_before"][0], d["load_after"][0]]), d)
    n = d["settings"]["tasks"]
    return [[f"study workers (2, pinned, no trim setting): {n} tasks, wall",
             f"{new['tasks_wall_s']:.1f} s (median task {new['median_task_cpu_s']:.2f} CPU-s)",
             f"the workers before (unpinned, dask's trim setting: {old['tasks_wall_s']:.1f} s)",
             f"{old['tasks_wall_s'] / new['tasks_wall_s']:.2f}x faster", load,
             "`results/bench_workers.json`"]]


def _rows_compile(d: dict) -> list[list[str]]:
    rows = {r["run"]: r for r in d["rows"]}
    load = _load_text([d["load_before"][0], d["load_after"][0]])
    src = "`results/bench_compile.json`"
    w, n = rows["warm"], rows["no_cache"]
    return [[f"second `tumbler-ode run {d['scene']}`, compilation cache warm",
             f"{w['wall_s']:.1f} s ({w['misses']} programs compiled, {w['hits']} read)",
             f"the same run without the cache ({n['wall_s']:.1f} s, {n['compiles']} compiled)",
             f"{n['wall_s'] / w['wall_s']:.2f}x faster", load, src]]


def _rows_closure(d: dict) -> list[list[str]]:
    return [[f"exact map in a user's `jax.jit`, protocol closed over ({d['points']:,} points x "
             f"{d['periods']} periods; bitwise equal: {'yes' if d['bitwise_equal'] else 'no'})",
             f"{d['closure_maps_per_s']:.3g} maps/s",
             f"protocol passed as an argument ({d['argument_maps_per_s']:.3g} maps/s)",
             f"{d['closure_over_argument_time']:.2f}x slower", _load_text([d["loadavg"]]),
             "`results/bench_closure.json`"]]


def _faster(r: float) -> str:
    return f"{r:.2f}x faster" if r >= 1.0 else f"{1.0 / r:.2f}x slower"


def _rows_pwi(d: dict) -> list[list[str]]:
    load = _load_text([d["load_before"][0], d["load_after"][0]])
    src = "`results/bench_pwi.json`"
    threads = " (1 thread)" if "jax_cpu_over_wall" in d else ""
    what = (f"cut-and-shuffle map (PWI), per point-period ({d['points']:,} points x "
            f"{d['periods']} periods, (57, 57)){threads}")
    val = f"{d['jax_ns']:.2f} ns"
    rows = [[what, val, f"NumPy, same formulas ({d['numpy_ns']:.1f} ns)",
             _faster(d["ratio_jax_vs_numpy"]), load, src]]
    if "c_plain_ns" in d:
        plain = "the plain compiled loop: " if threads else ""
        rows += [
            [what, val, f"C loop, {plain}one point at a time, `{d['c_plain_flags']}` "
             f"({d['c_plain_ns']:.2f} ns)", _faster(d["ratio_jax_vs_c_plain"]), load, src],
            [what, val, f"C loop, vectorised, `{d['c_vectorised_flags']}` "
             f"({d['c_vectorised_ns']:.2f} ns)", _faster(d["ratio_jax_vs_c_vectorised"]),
             load, src]]
        if "c_blocked_ns" in d:
            rows.append([what, val, f"C loop, vectorised, on blocks of {d['block']:,} points, "
                         f"`{d['c_vectorised_flags']}` ({d['c_blocked_ns']:.2f} ns)",
                         _faster(d["ratio_jax_vs_c_blocked"]), load, src])
        if "c_blocked_2t_ns" in d:
            # CPU time over wall time: 2 where both threads had a core, 1 where one did
            rows.append(["PWI map, `pwi.period_map` on 2 threads, per point-period (CPU "
                         f"time / wall time {d['jax_2t_cpu_over_wall']:.2f})",
                         f"{d['jax_2t_ns']:.2f} ns", "the same C loop on blocks, 2 OpenMP "
                         f"threads ({d['c_blocked_2t_ns']:.2f} ns; CPU / wall "
                         f"{d['c_blocked_2t_cpu_over_wall']:.2f})",
                         _faster(d["ratio_jax_2t_vs_c_blocked_2t"]), load, src])
        rows.append(["PWI map with the distance to the cutting lines tracked, per "
                     f"point-period{threads}", f"{d['jax_tracked_ns']:.2f} ns",
                     f"C loop, same, `{d['c_plain_flags']}` ({d['c_tracked_ns']:.2f} ns)",
                     _faster(d["ratio_jax_tracked_vs_c_tracked"]), load, src])
        ph = d["phi"]
        what = (f"time to Phi, (57, 57), N = {ph['periods']}, d = {ph['thickness']:g}, "
                f"{ph['samples']:,} points (`pwi.coverage`, 2 threads)")
        rows.append([what, f"{ph['jax_s']:.2f} s", f"C loop with the distance tracked, "
                     f"1 thread ({ph['c_tracked_s']:.2f} s)", _faster(ph["ratio_c_over_jax"]),
                     load, src])
        if "c_tracked_2t_s" in ph:
            rows.append([what, f"{ph['jax_s']:.2f} s", "the same C loop, 2 OpenMP threads "
                         f"({ph['c_tracked_2t_s']:.2f} s)", _faster(ph["ratio_c_2t_over_jax"]),
                         load, src])
    return rows


def _rows_split(d: dict) -> list[list[str]]:
    return [[f"Fickian split diffusion, {r['case']}, D = {r['D']:g} in the layer, dt = "
             f"{r['dt']:g} ({r['tracers']:,} tracers x {r['periods']} periods)",
             f"{r['split_us_per_tracer_period']:.3g} us per tracer-period",
             f"exact period map ({r['exact_us_per_tracer_period']:.3g} us)",
             f"{r['exact_periods_per_tracer_period']:.3g}x the exact period",
             _load_text([d["load_before"][0], d["load_after"][0]]), "`results/bench_split.json`"]
            for r in d["rows"]]


def table(root: Path | None = None) -> str:
    """The Markdown table from the committed JSON under `root` (default: this folder)."""
    root = Path(root) if root is not None else Path(__file__).resolve().parent
    rows: list[list[str]] = []
    for path, fn in ((root / "results" / "bench_exact.json", _rows_exact),
                     (root / "study" / "bench_study.json", _rows_study),
                     (root / "study" / "bench_study_paper.json",
                      lambda d: _rows_study(d, paper=True)),
                     (root / "results" / "bench_workers.json", _rows_workers),
                     (root / "results" / "bench_integrate.json", _rows_integrate),
                     (root / "results" / "bench_compile.json", _rows_compile),
                     (root / "results" / "bench_closure.json", _rows_closure),
                     (root / "results" / "bench_pwi.json", _rows_pwi),
                     (root / "results" / "bench_split.json", _rows_split)):
        d = _load(path)
        if d is not None:
            rows += fn(d)
    head = ["measure", "value", "baseline (same run)", "ratio", "load (1-min)", "source"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def write_readme(readme: Path, text: str) -> bool:
    """Replace the table between the markers of `readme`; True when it changed."""
    s = readme.read_text()
    if BEGIN not in s or END not in s:
        raise ValueError(f"{readme}: no {BEGIN} ... {END} markers")
    a, rest = s.split(BEGIN, 1)
    _, b = rest.split(END, 1)
    new = f"{a}{BEGIN}\n{text}\n{END}{b}"
    if new != s:
        readme.write_text(new)
    return new != s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="update validation/README.md")
    a = ap.parse_args(argv)
    t = table()
    print(t)
    if a.write:
        write_readme(Path(__file__).resolve().parent / "README.md", t)
    return 0


if __name__ == "__main__":
    sys.exit(main())
