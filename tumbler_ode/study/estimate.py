"""The cost of a study before it runs: maps, memory, disk and time of the runs asked for
(`estimate_study`), the refusal of a study that cannot run (`check_study_cost`), and the
dry run's text (`plan_study`). Nothing here creates or changes a store."""

from __future__ import annotations

import os

import numpy as np

from tumbler_ode import guard
from tumbler_ode.study import store as _store
from tumbler_ode.study.cluster import DEFAULT_MEMORY_LIMIT, memory_limit_bytes
from tumbler_ode.study.parameters import StudyParams, stored_params_dict, study_params

__all__ = [
    "WORKER_BASE_MEMORY",
    "task_memory",
    "estimate_study",
    "check_study_cost",
    "store_done_runs",
    "plan_study",
]

#: Resident memory of one idle local worker process (Python, NumPy, JAX, Dask imported),
#: counted per worker in the study's estimate.
WORKER_BASE_MEMORY = 300 * 2**20


def task_memory(params: StudyParams) -> float:
    """Bytes one task holds at its peak (an upper estimate): the tracers of all its shells
    with the temporaries of the batched map (~8 copies), and its curves `I`, `left_out`
    (float64 and int64, device and host copies)."""
    S = params.shape[3]
    tracers = S * params.N**2 * params.M**2
    return float(tracers * 3 * 8 * 8 + S * (params.periods + 1) * 16 * 2)


def _unlisted_store_memory(params: StudyParams) -> float:
    """Bytes of the store's `I` and `left_out` over the grid cells a list study does not
    run (the store's arrays span the grid of its values; they are held in memory when the
    store is created and verified). 0 for a grid study."""
    cells = int(np.prod(params.shape[:3])) - params.n_tasks
    return float(cells * params.shape[3] * (params.periods + 1) * (8 + 4))


def estimate_study(params: StudyParams, workers: int = 1, runs_done: int = 0
                   ) -> guard.Estimate:
    """The cost of the runs still to do (`guard.Estimate`): maps, memory (the tasks held at
    once, one per worker, plus the client's copy), disk (the store's arrays, uncompressed).
    A list study counts its listed runs only (and, in memory, the store's arrays of the
    cells it does not run)."""
    todo = params.n_runs - runs_done
    w = max(int(workers), 1)
    mem = task_memory(params) * (w + 1) + (WORKER_BASE_MEMORY * w if w > 1 else 0)
    mem += _unlisted_store_memory(params)
    disk = params.n_runs * (params.periods + 1) * (8 + 4) + params.n_runs * 64
    return guard.Estimate(maps=float(todo) * params.maps_per_run, memory=mem,
                          method=params.method.name,
                          # the stated rate is the whole machine's (2 workers or 2 XLA
                          # threads: bench_study), not a worker's
                          disk=disk, workers=1,
                          what=f"{w + 1} task(s) of {params.shape[3]} shells x "
                               f"{params.N**2 * params.M**2} tracers, {params.periods + 1} "
                               "samples of I(n)")


def check_study_cost(params: StudyParams, store, workers: int, local: bool,
                     memory_limit: float | None = None, runs_done: int = 0,
                     allow_large: bool | None = None) -> guard.Estimate:
    """Refuse a study that cannot run (`guard.CostError`, with the estimate): one task
    above a local worker's memory limit, the tasks in flight (one per worker, plus the
    client's copy, plus each worker process) above the available memory, the store above
    the free disk space, or the time above `guard.WORK_BUDGET_S` unless `allow_large`.

    **Returns:** the estimate (`estimate_study`)."""
    est = estimate_study(params, workers, runs_done)
    one = guard.Estimate(est.maps, task_memory(params), est.method,
                         what=f"one task: {params.shape[3]} shells x "
                              f"{params.N**2 * params.M**2} tracers, {params.periods + 1} "
                              "samples of I(n)")
    one.refuse_if_too_big("study", memory_limit=memory_limit if local else None,
                          allow_large=True)
    est.refuse_if_too_big("study", disk_path=store, allow_large=allow_large,
                          override="--allow-large (allow_large=True)")
    return est


def _finished_runs(path: str) -> int:
    import zarr  # optional (the study extra)

    g = zarr.open_group(path, mode="r")
    return int((np.asarray(g["fit_status"][...]) >= 0).sum())  # type: ignore[index]  # an Array


def store_done_runs(store, params: StudyParams, extend: bool = False) -> tuple[int, str]:
    """`(runs already in the store, status)` without creating or changing anything.

    **Raises:** `ValueError` for a store of other parameters (that `extend` cannot grow)."""
    path = os.fspath(store)
    if not os.path.exists(path):
        return 0, "new store (created when the study runs)"
    old = _store.read_store_params(path)
    new = stored_params_dict(path, params)
    diff = _store.differences(old, new)
    if diff and extend:
        _store.extension_map(old, new)  # raises if it cannot be extended
        return _finished_runs(path), ("existing store (extended to the new grid or list; "
                                      "finished runs kept)")
    if diff:
        raise ValueError(f"the store {path!r} holds a study with other parameters ("
                         + "; ".join(diff) + "): choose another store, the same "
                         "parameters to resume, or extend=True to grow it")
    return _finished_runs(path), "existing store (resumed)"


def _what(params: StudyParams) -> str:
    """The study's protocols in a few words (the dry run's second line)."""
    S = params.shape[3]
    if params.protocols_deg is None:
        return (f"grid: eps {list(params.eps)}, {len(params.theta_z_deg)} x "
                f"{len(params.theta_x_deg)} angle pairs, {S} shells")
    return (f"list: {params.n_tasks} protocols (eps {list(params.eps)}, {len(params.theta_z_deg)}"
            f" theta_z and {len(params.theta_x_deg)} theta_x values), {S} shells")


def plan_study(store, params: StudyParams | None = None, n_workers: int | None = None,
               scheduler: str | None = "local", memory_limit=DEFAULT_MEMORY_LIMIT,
               allow_large: bool | None = None, extend: bool = False) -> str:
    """What `run_study` would do (the text of `tumbler-ode study --dry-run`): runs, tasks,
    maps, memory, disk and time at the stated rate, and whether a real run would be
    refused (`check_study_cost`); creates nothing. A list study counts its listed runs."""
    params = study_params() if params is None else params
    done, status = store_done_runs(store, params, extend)
    local = scheduler not in (None, "none") and "://" not in str(scheduler)
    w = (n_workers or os.cpu_count() or 1) if local else 1
    est = estimate_study(params, w, done)
    try:
        check_study_cost(params, store, w, local, memory_limit_bytes(memory_limit), done,
                         allow_large)
        verdict = "  a real run would start (within memory, disk and the time budget)"
    except guard.CostError as e:
        verdict = f"  a real run would be refused: {e}"
    where = (f"local cluster of {w} worker(s)" if local else
             "in process" if scheduler in (None, "none") else f"the cluster at {scheduler}")
    return "\n".join([
        f"study {os.fspath(store)}: {status}",
        f"  {_what(params)}; p = {params.periods}, N = {params.N}, M = {params.M}, "
        f"method {params.method.describe()}",
        f"  runs: {params.n_runs} in {params.n_tasks} tasks; {done} done, "
        f"{params.n_runs - done} to run on {where}",
        f"  {est.text()}",
        verdict,
    ])
