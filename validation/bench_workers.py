"""Benchmark: what the study's local workers cost per task, for the two settings
`study.cluster.local_cluster` chooses: workers pinned to their cores, and dask's
`MALLOC_TRIM_THRESHOLD_` unset.

For each of the four combinations (pinned or not, dask's `MALLOC_TRIM_THRESHOLD_=65536` or
unset) a LocalCluster of 2 workers x 1 thread is started, warmed (compiled) as the study
does, and runs the same `tasks` study tasks (one `(eps, theta_z, theta_x)`, its 10 shells,
N = 14, M = 10, 200 periods); each task's wall and CPU time is measured on the worker
that ran it. The four combinations run in turn, `rounds` times, so that a change of the
machine's speed during the run (this is a virtual machine: the hypervisor's "steal" is
recorded) falls on all of them. The baseline, measured in the same run: the combination
the study used before (unpinned, trim set). Reported: the median task CPU-s and wall per
combination, the wall of all its tasks, and each against the baseline.

Usage: `python validation/bench_workers.py [--quick | --full] [--tasks 8] [--rounds 2]
[--out validation/results]` (writes `OUT/bench_workers.json`).
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import harness as V
import numpy as np

FULL = dict(tasks=8, rounds=2, periods=200)
QUICK = dict(tasks=2, rounds=1, periods=20)
HELP = dict(tasks="study tasks per combination (2 workers share them)",
            rounds="times each combination runs (in turn with the others)",
            periods="periods per run")
#: (pinned, dask's trim threshold set): the first is the study's choice, the last the old one
COMBOS = ((True, False), (False, False), (True, True), (False, True))
TRIM = "MALLOC_TRIM_THRESHOLD_"


def _timed_task(*args):
    """One study task on a worker: `(pid, wall s, CPU s of this process)`."""
    from tumbler_ode.study import run as study

    t, c = time.perf_counter(), time.process_time()
    study.task_curves(*args)
    return os.getpid(), time.perf_counter() - t, time.process_time() - c


def _env(name: str):
    return os.environ.get(name)


def measure(params, pinned: bool, trim: bool, tasks: int) -> dict:
    """Start a 2-worker LocalCluster with the combination, warm it, run `tasks` tasks."""
    from dask.distributed import Client

    from tumbler_ode.study import cluster as study_cluster
    from tumbler_ode.study import run as study

    saved = os.environ.pop(TRIM, None)
    if trim:
        os.environ[TRIM] = "65536"  # dask's default (this process's value wins)
    try:
        cluster = study_cluster.local_cluster(2, 1, dashboard_address=None)
    finally:
        os.environ.pop(TRIM, None)
        if saved is not None:
            os.environ[TRIM] = saved
    client = Client(cluster)
    try:
        pin = getattr(cluster, "tumbler_ode_worker_cores", None) if pinned else None
        client.run(study.warm_worker, len(params.rbar[0]), params.periods, params.N,
                   params.M, None, pin)
        st, t0 = V.cpu_steal(), time.perf_counter()
        futs = [client.submit(_timed_task, params.rbar[0], params.protocol(0, k % 15, 3),
                              params.periods, params.N, params.M, None, pure=False)
                for k in range(tasks)]
        res = [f.result() for f in futs]
        wall = time.perf_counter() - t0
        envs = client.run(_env, TRIM)
    finally:
        client.close()
        cluster.close()
    return dict(pinned=pinned, trim_set=trim, tasks_wall_s=wall,
                task_wall_s=[r[1] for r in res], task_cpu_s=[r[2] for r in res],
                workers=len({r[0] for r in res}), steal_fraction=V.steal_fraction(st),
                worker_trim_env=sorted({str(v) for v in envs.values()}))


def run(mode: str, out: Path, **options) -> dict:
    """Measure, write `out/bench_workers.json`, return its content."""
    from tumbler_ode import study

    a = V.settings(mode, FULL, QUICK, options)
    params = study.study_params(periods=a.periods)
    load0, st0 = os.getloadavg(), V.cpu_steal()
    rows = []
    for r in V.sweep(range(a.rounds), "bench_workers: rounds", unit="round"):
        for pinned, trim in COMBOS:
            m = measure(params, pinned, trim, a.tasks)
            m["round"] = r
            rows.append(m)
            print(f"[round {r}] pinned {pinned!s:5} trim set {trim!s:5}: {a.tasks} tasks in "
                  f"{m['tasks_wall_s']:.1f} s, median task {np.median(m['task_cpu_s']):.2f} "
                  f"CPU-s, steal {m['steal_fraction'] or 0:.0%}", flush=True)
    summary = {}
    for pinned, trim in COMBOS:
        ms = [m for m in rows if (m["pinned"], m["trim_set"]) == (pinned, trim)]
        summary[f"pinned={pinned}, trim_set={trim}"] = dict(
            median_task_cpu_s=float(np.median([c for m in ms for c in m["task_cpu_s"]])),
            median_task_wall_s=float(np.median([c for m in ms for c in m["task_wall_s"]])),
            tasks_wall_s=float(np.mean([m["tasks_wall_s"] for m in ms])))
    base = summary["pinned=False, trim_set=True"]
    for s in summary.values():
        s["tasks_wall_over_baseline"] = s["tasks_wall_s"] / base["tasks_wall_s"]
        s["task_cpu_over_baseline"] = s["median_task_cpu_s"] / base["median_task_cpu_s"]
    res = dict(machine=platform.platform(), cpu_count=os.cpu_count(), mode=mode,
               settings=dict(tasks=a.tasks, rounds=a.rounds, periods=a.periods, workers=2,
                             shells=len(params.rbar[0]), N=params.N, M=params.M),
               baseline="pinned=False, trim_set=True (the study's workers before)",
               summary=summary, rows=rows, load_before=load0, load_after=os.getloadavg(),
               steal_fraction=V.steal_fraction(st0))
    V.write_json(Path(out) / "bench_workers.json", res, indent=1)
    for k, s in summary.items():
        print(f"{k}: median task {s['median_task_cpu_s']:.2f} CPU-s, all tasks "
              f"{s['tasks_wall_s']:.1f} s ({s['tasks_wall_over_baseline']:.2f}x the baseline)")
    return res


def main(argv=None) -> int:
    """`python validation/bench_workers.py [--quick | --full] [--out DIR] [--tasks N] ...`"""
    return V.settings_main(__doc__, FULL, run, argv, help=HELP)


if __name__ == "__main__":
    sys.exit(main())
