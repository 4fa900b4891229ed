"""Running a study: tasks on Dask into a resumable zarr store.

- a *task* is one `(eps, theta_z, theta_x)` with all its shells (`task_curves`): the exact
  map advances the tracers of all its runs together in one compiled kernel, so every task
  has the same shapes and each worker compiles once (`warm_worker`, before the first task);
- tasks run on a `dask.distributed` cluster (`tumbler_ode.study.cluster`): a `LocalCluster`
  sized to the machine by default, an existing cluster by address, or in this process
  (`scheduler="none"`);
- the client fits `tau, bias` (`mixing.fit_tau_bias`) as results arrive and persists each
  finished task at once (`tumbler_ode.study.store`): rerunning resumes, skipping finished
  tasks; an interruption loses no finished task and never leaves a corrupt store.

A study is the full grid or a list of protocols (`parameters.study_params(protocols_deg=)`);
a list study runs only its listed tasks. Numbers do not depend on where a task runs or on
the tasks beside it: 1 worker, 2 workers and no cluster give the same store bit for bit, a
listed protocol equals its grid cell, and a cell equals `mixing.intensity_curve` (tested).
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from tumbler_ode import __version__, guard
from tumbler_ode import progress as progress_lines
from tumbler_ode.analysis import mixing
from tumbler_ode.core import model
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.methods import Method
from tumbler_ode.study import store as _store
from tumbler_ode.study.cluster import (
    DEFAULT_DASHBOARD,
    DEFAULT_MEMORY_LIMIT,
    StudyClient,
    check_dashboard_address,
    memory_limit_bytes,
    pin_to_cores,
)
from tumbler_ode.study.estimate import check_study_cost, estimate_study, store_done_runs
from tumbler_ode.study.memory import PeakRSS
from tumbler_ode.study.parameters import (
    CONVENTIONS,
    StudyParams,
    stored_params_dict,
    study_params,
)

__all__ = [
    "task_curves",
    "warm_worker",
    "StudySummary",
    "run_study",
    "load_study",
]


def _fast_kernel(method: Method) -> bool:
    """Whether `method` is the exact map of the one compiled batched kernel."""
    return bool(method.is_exact_map and method.options().get("math") == "fast")


def task_curves(rbar: Sequence[float] | np.ndarray, protocol: Protocol, periods: int, N: int,
                M: int, method: Method | None = None):
    """Intensity curves of all shells `rbar` of one protocol (a study task).

    The exact map (default): `mixing.intensity_curves_unchecked`, the one compiled kernel
    of every entry point, on all the task's shells at once (a stored curve is bitwise
    identical to `mixing.intensity_curve` of the same run: a run's numbers do not depend on
    the runs beside it); any other `Method`: `mixing.intensity_curve` run by run.

    **Returns:** `(I, left_out)`: NumPy arrays of shape `(len(rbar), periods + 1)`.
    """
    rb = np.asarray(rbar, np.float64)
    if method is None or _fast_kernel(method):
        return mixing.intensity_curves_unchecked(rb, protocol, periods, N, M)
    curves = [mixing.intensity_curve(float(r), protocol, periods, N=N, M=M, method=method)
              for r in rb]
    return np.stack([c.I for c in curves]), np.stack([c.left_out for c in curves])


def warm_worker(n_shells, periods, N, M, method: Method | None = None, pin=None,
                dask_worker=None):
    """Compile the task function once in this process (a worker), with the task's shapes;
    first, with `pin` (`{worker name: cores}`, our own LocalCluster), pin the worker to its
    cores so that its XLA thread pool has as many threads as it has cores."""
    if pin and dask_worker is not None and dask_worker.name in pin:
        pin_to_cores(pin[dask_worker.name])
    if method is None or _fast_kernel(method):
        task_curves(np.linspace(0.3, 0.9, n_shells), Protocol.symmetric_deg(0.15, 5.0, 5.0),
                    periods, N, M)
    return os.getpid()


def _task_on_worker(*args):
    """`task_curves` on a worker, tagged with the process that ran it."""
    return os.getpid(), task_curves(*args)


def _key_of(params_key: str, ix) -> str:
    return f"study-{params_key}-{ix[0]}-{ix[1]}-{ix[2]}"


@dataclasses.dataclass
@dataclasses.dataclass
class StudySummary:
    """What `run_study` did.

    - `runs_total`, `runs_skipped` (already in the store), `runs_computed` (this call);
    - `complete`: every run of the study is in the store;
    - `wall_s`: wall time of this call (cluster start included), `compute_s`: from the
      first submitted task to the last persisted one;
    - `maps`: single-rotation maps computed, `maps_per_s = maps / compute_s`;
    - `peak_rss_bytes`: peak resident memory of this process and its children (a local
      cluster's scheduler and workers; not of a remote cluster);
    - `workers`: processes that could run tasks: the cluster's workers (warmed), or 1 in
      process (this process); `in_process`: no cluster was used;
    - `workers_used`: distinct processes that ran at least one task of this call;
    - `lost_workers`: workers lost during the call (their tasks were rescheduled).
    """

    store: str
    runs_total: int
    runs_skipped: int
    runs_computed: int
    complete: bool
    wall_s: float
    compute_s: float
    maps: int
    maps_per_s: float
    peak_rss_bytes: int
    workers: int
    in_process: bool = False
    workers_used: int = 0
    lost_workers: int = 0

    def text(self) -> str:
        """A one-paragraph summary for the terminal and logs."""
        if self.in_process:
            where = "in process (1 worker: this process)"
        else:
            where = f"{self.workers} worker(s), {self.workers_used} ran tasks"
            if self.lost_workers:
                where += f", {self.lost_workers} lost (tasks rescheduled)"
        return (f"study store {self.store}: {self.runs_computed} runs computed, "
                f"{self.runs_skipped} already done, "
                f"{self.runs_skipped + self.runs_computed}/{self.runs_total} in the store"
                f"{'' if self.complete else ' (incomplete: rerun to resume)'}; "
                f"wall {self.wall_s:.1f} s (compute {self.compute_s:.1f} s), "
                f"{self.maps:.3g} maps, {self.maps_per_s:.3g} maps/s, "
                f"{where}, peak memory {self.peak_rss_bytes / 2**20:.0f} MiB")


class _TaskWriter:
    """Writes each finished task to the store (its fit with it) and counts its runs; the
    progress bar, when set, advances by the task's runs."""

    def __init__(self, group, params: StudyParams, pend, S: int):
        self.group, self.params, self.pend, self.S = group, params, pend, S
        self.computed = 0
        self.bar = None

    def persist(self, ix, res) -> None:
        I, left = res
        fit = mixing.fit_tau_bias(I)
        sh = self.pend[ix]
        _store.write_task(self.group, ix, I, left, fit,
                          shells=None if len(sh) == self.S else sh)
        self.computed += len(sh)
        if self.bar is not None:
            self.bar.update(len(sh))

    def task_args(self, ix) -> tuple[tuple[float, ...], Any]:  # (shells, Protocol)
        ie, iz, ix_ = ix
        rb = tuple(self.params.rbar[ie][s] for s in self.pend[ix])
        return (rb, self.params.protocol(ie, iz, ix_))


def run_study(store: str | os.PathLike, params: StudyParams | None = None, *,
              client=None, scheduler: str | None = "local", n_workers: int | None = None,
              threads_per_worker: int | None = None, max_runs: int | None = None,
              progress: bool = True, log=None, warn=None,
              memory_limit=DEFAULT_MEMORY_LIMIT,
              dashboard_address: str | None = DEFAULT_DASHBOARD,
              extend: bool = False, pin_workers: bool = True,
              allow_large: bool | None = None) -> StudySummary:
    """Run (or resume) a parametric study into the zarr store `store`.

    **Arguments:**

    - `store`: path of the zarr store; created if missing, else resumed (it must hold the
      same parameters, or a smaller grid or list with `extend=True`).
    - `extend`: grow a store of a smaller grid or list (new eps, angles, listed protocols or
      shells; the same periods, N, M and method) to `params` (`store.extend_store`):
      finished runs are
      copied, not recomputed, and a task that gained shells runs only its new shells.
    - `params`: a `StudyParams` (default: the paper's study, `study_params()`): the grid,
      or a list of protocols (`study_params(protocols_deg=...)`: only those runs).
    - `client`: an existing `dask.distributed.Client` (then `scheduler` is ignored).
    - `scheduler`: `"local"` (a `LocalCluster` of `n_workers` processes, default one per
      core, `threads_per_worker` XLA threads each, `memory_limit` each, every listener on
      127.0.0.1), a scheduler address (`tcp://...` or `tls://...`) of an existing cluster,
      or `"none"`/`None` (run the tasks in this process).
    - `pin_workers`: pin the local cluster's workers to disjoint sets of
      `threads_per_worker` cores (default; XLA then starts as many threads as a worker has
      cores; `validation/bench_study.py` measures both, its configurations a and d).
      `False` lets them share every core.
    - `dashboard_address`: where the local cluster's dashboard listens (default
      `127.0.0.1:0`: this machine only, a free port; `"0.0.0.0:8787"` exposes it to the
      network; `None`: no dashboard). Its URL is logged.
    - `max_runs`: compute at most this many runs in this call (whole tasks; for tests and
      partial runs); the store stays resumable.
    - `progress`: show a tqdm progress bar (runs, ETA).
    - `log`: a callable taking a line of text (e.g. `print`), or `None`; `warn`: the same
      for warnings (a lost worker and the tasks rescheduled; default: `log`).
    - `allow_large`: run a study estimated above `guard.WORK_BUDGET_S` instead of refusing.

    Resuming verifies the store first (`store.verify_store`): tasks whose chunks cannot be
    read or whose arrays do not match their checksum, or that are marked done with runs
    missing, are named (`warn`), reset and recomputed with the missing ones. The arguments,
    the cost and the scheduler (or the local cluster) are checked before a new store is
    created, so a refused or failed start leaves nothing behind.

    **Returns:** a `StudySummary`.

    **Raises:** `ValueError` for invalid arguments, a store of other parameters, or buffers
    that would not fit in memory (`guard.CostError`, with the estimate);
    `guard.Interrupted` (a `KeyboardInterrupt`) on SIGINT/SIGTERM, after the cluster is
    closed, saying how many runs are in the store (every finished task is kept).
    """
    t_start = time.perf_counter()
    params, max_runs, n_workers, threads_per_worker, dashboard_address, sched, mem_limit = (
        _checked_args(params, max_runs, n_workers, threads_per_worker, memory_limit,
                      dashboard_address, client, scheduler))
    say = log or (lambda s: None)
    say_warn = warn or say
    guard.check_output(store, "dir", option="store")
    local = client is None and sched == "local"
    w_est = (n_workers or os.cpu_count() or 1) if local else 1
    done_before, _ = store_done_runs(store, params, extend)
    check_study_cost(params, store, w_est, local, mem_limit, done_before, allow_large)
    pdict = stored_params_dict(store, params)
    attrs = {"tumbler_ode_version": __version__, "conventions": CONVENTIONS,
             "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    mem = PeakRSS()
    dask_client = StudyClient(client, sched, n_workers, threads_per_worker, memory_limit,
                              dashboard_address, say, say_warn)
    start_first = client is None and sched != "none" and max_runs != 0
    group, created = _open_store(store, pdict, attrs, extend, dask_client, start_first,
                                 say_warn)
    S = params.shape[3]
    tasks = params.tasks()
    todo, pend, skipped = _pending(group, tasks, max_runs, S)
    say(f"{'created' if created else 'resuming'} {store}: {params.n_runs} runs in "
        f"{params.n_tasks} tasks of {S} shells, {skipped} runs done, "
        f"{sum(len(pend[ix]) for ix in todo)} to run")
    if todo:
        say(estimate_study(params, w_est, skipped).text())

    pids: set[int] = set()
    lost: list[str] = []
    key = _store.params_hash(pdict)
    w = _TaskWriter(group, params, pend, S)
    on_event = _lost_worker_reporter(params, {_key_of(key, ix): ix for ix in todo}, lost,
                                     say_warn)
    try:
        with mem, guard.interrupts():
            client, n_used, t0 = _run_tasks(dask_client, client, sched, todo, w, key, pids,
                                            on_event, progress and bool(todo), skipped,
                                            pin_workers, say)
    except KeyboardInterrupt as e:
        now = int((np.asarray(group["fit_status"][...]) >= 0).sum())
        raise guard.Interrupted.wrap(
            e, f"after {now} of {params.n_runs} runs ({w.computed} computed in this call; "
               f"every finished task is in {os.fspath(store)}); rerun the same command to "
               "resume") from None
    summary = _finish(store, group, tasks, w, skipped, t_start, t0, mem.peak, client is None,
                      n_used, len(pids), len(lost))
    say(summary.text())
    return summary


def _finish(store, group, tasks, w: _TaskWriter, skipped, t_start, t0, peak, in_proc, n_used,
            workers_used, lost) -> StudySummary:
    """Consolidate a complete store. **Returns:** the call's `StudySummary` (wall time from
    `t_start`, compute time from `t0`, both to now)."""
    params = w.params
    t_end = time.perf_counter()
    compute_s = max(t_end - t0, 1e-9)
    computed = w.computed
    maps = computed * params.maps_per_run
    now_done = _store.done_mask(group)
    complete = bool(all(now_done[ix] for ix in tasks))
    if complete:
        _store.consolidate(group)
    return StudySummary(str(store), params.n_runs, skipped, computed, complete,
                        t_end - t_start, compute_s, maps, maps / compute_s if computed else 0.0,
                        peak, 1 if in_proc else n_used, in_proc, workers_used, lost)


def _checked_args(params, max_runs, n_workers, threads_per_worker, memory_limit,
                  dashboard_address, client, scheduler):
    """`run_study`'s arguments checked and normalised. **Returns:** `(params, max_runs,
    n_workers, threads_per_worker, dashboard_address, scheduler, memory limit in bytes)`."""
    params = study_params() if params is None else params
    if not isinstance(params, StudyParams):
        raise ValueError("params must be a StudyParams (see study.study_params)")
    max_runs = model.check_optional_int(max_runs, "max_runs", 0)
    n_workers = model.check_optional_int(n_workers, "n_workers", 1)
    threads_per_worker = model.check_optional_int(threads_per_worker, "threads_per_worker", 1)
    mem_limit = memory_limit_bytes(memory_limit)
    dashboard_address = check_dashboard_address(dashboard_address)
    sched = _check_scheduler(client, scheduler)
    return params, max_runs, n_workers, threads_per_worker, dashboard_address, sched, mem_limit


def _run_tasks(dask_client, client, sched, todo, w: _TaskWriter, key, pids, on_event,
               bar: bool, skipped: int, pin_workers: bool, say):
    """Run the tasks `todo` and persist each (`w`): in this process, or on the cluster
    (started here when it is ours and not yet started); the progress bar (`bar`) and the
    client are closed on the way out, whatever happens.

    **Returns:** `(client, workers used, start of the computation)`; `client` is `None`
    when the tasks ran in this process."""
    params = w.params
    n_used = 0
    t0 = time.perf_counter()
    args = (params.periods, params.N, params.M, params.method)
    try:
        if todo and client is None and sched != "none" and not dask_client.started:
            dask_client.start()
        client = dask_client.client
        if bar:
            # a bar on a terminal; lines with rate and time left in a log
            w.bar = progress_lines.bar(params.n_runs, initial=skipped, unit="run",
                                       desc="study", smoothing=0.05, dynamic_ncols=True)
        t0 = time.perf_counter()
        if not todo:
            pass
        elif client is None:
            for ix in todo:
                rb, prot = w.task_args(ix)
                w.persist(ix, task_curves(rb, prot, *args))
            pids.add(os.getpid())
        else:
            pin = dask_client.worker_cores if pin_workers else None
            n_used, t0 = _run_on_cluster(client, todo, w.task_args, args, key, w.persist,
                                         pids, on_event, pin, w.S, say)
    finally:
        if w.bar is not None:
            w.bar.close()
        dask_client.close()
    return client, n_used, t0


def _open_store(store, pdict, attrs, extend, dask_client, start_first, say_warn):
    """Create or open the store (damaged tasks of an existing one reset); for a new store
    with `start_first`, the scheduler is started before the store is created, so a failed
    start leaves nothing behind. The client is closed on any failure here.

    **Returns:** `(group, created)`."""
    if start_first and not os.path.exists(os.fspath(store)):
        with guard.interrupts():
            try:
                dask_client.start()
            except BaseException:
                dask_client.close()
                raise
    try:
        group, created = _store.create_or_open_store(store, pdict, attrs, extend=extend)
        if not created:
            _reset_damaged(group, say_warn)
    except BaseException:
        dask_client.close()
        raise
    return group, created


def _check_scheduler(client, scheduler) -> str:
    """`scheduler` as a string (`"none"` for `None`), checked unless a client is given."""
    sched = "none" if scheduler is None else str(scheduler)
    if client is None and sched not in ("local", "none") and "://" not in sched:
        raise ValueError(f"scheduler must be 'local', 'none' or an address like "
                         f"'tcp://host:8786', got {scheduler!r}")
    return sched


def _run_on_cluster(client, todo, task_args, args, key, persist, pids, on_event, pin, S,
                    say) -> tuple[int, float]:
    """Warm every worker (compile), submit the tasks `todo` and `persist` each result as it
    arrives; lost workers are reported through `on_event` (the scheduler's event topic).
    On an interrupt the tasks still queued are cancelled.

    **Returns:** `(workers used, the time the computation started after the warm-up)`."""
    from dask.distributed import as_completed  # optional (study extra)

    t0 = time.perf_counter()
    subscribed = False
    try:
        try:
            client.subscribe_topic("all", on_event)
            subscribed = True
        except Exception:  # pragma: no cover - an old scheduler
            pass
        workers = client.run(warm_worker, S, *args, pin)
        n_used = len(workers)
        say(f"{n_used} worker(s) warmed (compiled) in {time.perf_counter() - t0:.1f} s")
        t0 = time.perf_counter()
        futs = {}
        for ix in todo:
            f = client.submit(_task_on_worker, *task_args(ix), *args, pure=False,
                              key=_key_of(key, ix))
            futs[f.key] = (f, ix)
        try:
            for f in as_completed([f for f, _ in futs.values()]):
                pid, res = f.result()
                pids.add(pid)
                persist(futs.pop(f.key)[1], res)
        finally:
            if futs:  # interrupted: drop the tasks still queued
                client.cancel([f for f, _ in futs.values()])
        return n_used, t0
    finally:
        if subscribed:
            try:
                client.unsubscribe_topic("all")
            except Exception:  # pragma: no cover
                pass


def _reset_damaged(group, say_warn) -> None:
    """Verify an existing store (`store.verify_store`) and reset its corrupt or
    inconsistent tasks, naming them (at most 20 lines), so that they are recomputed."""
    check = _store.verify_store(group)
    if not check.bad:
        return
    for line in check.lines()[:20]:
        say_warn(f"store: {line}; recomputed")
    if len(check.bad) > 20:
        say_warn(f"store: and {len(check.bad) - 20} more corrupt or inconsistent tasks; "
                 "recomputed")
    _store.reset_tasks(group, check.bad)


def _pending(group, tasks: list, max_runs: int | None, S: int):
    """`(todo, pend, skipped)`: the study's `tasks` not done, in a fixed pseudo-random order
    (a partial store is an unbiased subsample of the study, not its first rows), cut to
    about `max_runs` runs; `pend[ix]`: the shells still to run of each (all of them, except
    in a task that gained shells); `skipped`: the runs already finished."""
    done = _store.done_mask(group)
    finished = np.asarray(group["fit_status"][...]) >= 0  # per run
    order = np.random.default_rng(0).permutation(len(tasks))
    todo = [tasks[t] for t in order if not done[tasks[t]]]
    for ix in todo:  # data written but `done` not (interrupted in write_task): redo it all
        if finished[ix].all():
            finished[ix] = False
    skipped = int(finished.sum())
    pend = {ix: np.flatnonzero(~finished[ix]) for ix in todo}
    if max_runs is not None:
        todo = todo[: -(-max_runs // S) if max_runs else 0]
    return todo, pend, skipped


def _lost_worker_reporter(params: StudyParams, keys: dict, lost: list, say_warn):
    """A handler of the scheduler's events that reports each worker lost unexpectedly, with
    the study's tasks it held (they are rescheduled by Dask), and appends it to `lost`."""

    def label(k: str) -> str:
        ix = keys.get(k)
        if ix is None:
            return k
        ie, iz, ix_ = ix
        return (f"(eps {params.eps[ie]:g}, theta_z {params.theta_z_deg[iz]:g}, theta_x "
                f"{params.theta_x_deg[ix_]:g})")

    def on_event(event):
        try:
            msg = event[1] if isinstance(event, tuple) else event
            if not isinstance(msg, dict) or msg.get("action") != "remove-worker" \
                    or msg.get("expected"):
                return
            ks = [k for k in (set(msg.get("processing-tasks") or ())
                              | set(msg.get("lost-computed-tasks") or ()))
                  if str(k) in keys]
            lost.append(str(msg.get("worker")))
            what = ", ".join(label(str(k)) for k in sorted(map(str, ks))[:8])
            more = f" and {len(ks) - 8} more" if len(ks) > 8 else ""
            say_warn(f"lost worker {msg.get('worker')}: {len(ks)} task(s) rescheduled on the "
                     f"other workers" + (f": {what}{more}" if ks else ""))
        except Exception:  # pragma: no cover - a report must never break the study
            pass

    return on_event


def load_study(store):
    """The study store as an `xarray.Dataset` (see `tumbler_ode.study.store`), verified
    first (a store with corrupt or inconsistent tasks is refused, naming them)."""
    return _store.open_dataset(store)
