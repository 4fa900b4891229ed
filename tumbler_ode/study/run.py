"""The parametric study of the seed paper (Figs. 3 and 7) on Dask, into a resumable store.

The paper's study (`docs/MODEL.md`, "The paper's study"): `eps in {0.15, 0.05}`,
`theta_z, theta_x in {5, 30, ..., 355}` degrees, 10 shells `Rbar` equispaced from `eps + 0.1`
to `0.95`, `N = 14`, `M = 10`, `p = 200` periods: 4,500 runs, 3.5e10 single-rotation maps.

Execution:

- a *task* is one `(eps, theta_z, theta_x)` with all its shells:
  `mixing.intensity_curves_unchecked` advances the tracers of all its runs together
  (10 x 19,600 = 196,000 tracers for the paper) in one compiled kernel, so every task has
  the same shapes and each worker compiles once (warmed with `client.run` before the first
  task);
- tasks run on a `dask.distributed` cluster: a `LocalCluster` sized to the machine by
  default, an existing cluster by address, or in this process (`scheduler="none"`);
- the client fits `tau, bias` (`mixing.fit_tau_bias`) as results arrive and persists each
  finished task at once (`tumbler_ode.study.store`): rerunning resumes, skipping finished tasks;
  an interruption loses no finished task and never leaves a corrupt store.

Numbers do not depend on where a task runs: 1 worker, 2 workers and no cluster give the
same store bit for bit (tested), and a cell equals `mixing.intensity_curve`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from tumbler_ode.study import store as _store

__all__ = [
    "PAPER_EPS",
    "PAPER_THETA_DEG",
    "PAPER_SHELLS",
    "STUDY_METHODS",
    "theta_grid",
    "paper_rbar",
    "StudyParams",
    "study_params",
    "StudySummary",
    "run_study",
    "task_curves",
]

PAPER_EPS = (0.15, 0.05)
PAPER_THETA_DEG = tuple(float(t) for t in range(5, 356, 25))
PAPER_SHELLS = 10
#: `"exact"`: closed-form map, batched; `"diffrax"`, `"scipy"`: integrated, one run at a time.
STUDY_METHODS = ("exact", "diffrax", "scipy")
CONVENTIONS = ("docs/MODEL.md: N x N equal-area bins of the bulk zone (phi = atan2(x, z), "
               "equal heights in y), M x M tracers per bin, gray where x >= 0, layer tracers "
               "left out at sampling, empty bins skipped; fit (I(0) - bias) exp(-n/tau) + bias "
               "over n = 0..p; angles in degrees; symmetric eps_z = eps_x = eps")


def theta_grid(start: float = 5.0, step: float = 25.0, stop: float = 355.0) -> tuple:
    """Angles `start, start + step, ..., <= stop` in degrees (`stop` included when on the grid).

    **Raises:** `ValueError` unless `step > 0` and `0 <= start <= stop`.
    """
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"angle step must be > 0, got {step!r}")
    if not (np.isfinite(start) and np.isfinite(stop) and 0 <= start <= stop):
        raise ValueError(f"need 0 <= angle start <= angle stop, got {start!r}, {stop!r}")
    n = int(np.floor((stop - start) / step + 1e-9)) + 1
    return tuple(float(round(start + i * step, 12)) for i in range(n))


def paper_rbar(eps: float, n_shells: int = PAPER_SHELLS) -> tuple:
    """The paper's shells: `n_shells` equispaced `Rbar` from `eps + 0.1` to `0.95`."""
    if n_shells == 1:
        return (round(float(eps) + 0.1, 12),)
    return tuple(float(round(r, 12)) for r in np.linspace(eps + 0.1, 0.95, n_shells))


@dataclasses.dataclass(frozen=True)
class StudyParams:
    """The parameters of a study (validated by `study_params`; JSON in the store).

    - `eps`: layer depths; `theta_z_deg`, `theta_x_deg`: angle grids in degrees;
    - `rbar`: the shells per `eps` (one tuple of equal length per `eps`);
    - `periods`, `N`, `M`: periods `p`, bins and tracers per direction;
    - `method`: one of `STUDY_METHODS`; `solver_opts`: options of an integrated method.
    """

    eps: tuple
    theta_z_deg: tuple
    theta_x_deg: tuple
    rbar: tuple
    periods: int = 200
    N: int = 14
    M: int = 10
    method: str = "exact"
    solver_opts: tuple = ()

    def to_dict(self) -> dict:
        """JSON-serialisable dictionary (what the store records and compares)."""
        d = dataclasses.asdict(self)
        d["eps"] = list(self.eps)
        d["theta_z_deg"] = list(self.theta_z_deg)
        d["theta_x_deg"] = list(self.theta_x_deg)
        d["rbar"] = [list(r) for r in self.rbar]
        d["solver_opts"] = {k: v for k, v in self.solver_opts}
        return d

    @property
    def shape(self) -> tuple:
        """`(eps, theta_z, theta_x, shell)` sizes."""
        return (len(self.eps), len(self.theta_z_deg), len(self.theta_x_deg), len(self.rbar[0]))

    @property
    def n_runs(self) -> int:
        return int(np.prod(self.shape))

    @property
    def n_tasks(self) -> int:
        return int(np.prod(self.shape[:3]))

    def protocol(self, ie: int, iz: int, ix: int):
        """The `Protocol` of grid cell `(eps[ie], theta_z_deg[iz], theta_x_deg[ix])`
        (degrees converted once, by `Protocol.symmetric_deg`)."""
        from tumbler_ode.core.protocol import Protocol

        return Protocol.symmetric_deg(self.eps[ie], self.theta_z_deg[iz],
                                      self.theta_x_deg[ix])

    def method_object(self):
        """The study's method as a `Method` (`None` for the exact map's fast kernel)."""
        from tumbler_ode.methods import Exact, method_from_name

        m = method_from_name(self.method, **dict(self.solver_opts))
        return None if m == Exact() else m

    @property
    def maps_per_run(self) -> int:
        """Single-rotation maps of one run: tracers x periods x 2 rotations."""
        return self.N**2 * self.M**2 * self.periods * 2


def _positive_int(v, name, lo=1):
    from tumbler_ode.core import model

    return model.check_int(v, name, lo)  # the one integer validator


def study_params(eps: Sequence[float] = PAPER_EPS,  # noqa: C901
                 theta_z_deg: Sequence[float] = PAPER_THETA_DEG,
                 theta_x_deg: Sequence[float] | None = None,
                 n_shells: int = PAPER_SHELLS,
                 rbar: Sequence[float] | None = None,
                 periods: int = 200, N: int = 14, M: int = 10,
                 method: str = "exact", solver_opts: dict | None = None) -> StudyParams:
    """Validated study parameters (the paper's study by default).

    **Arguments:**

    - `eps`: layer depths in `(0, 1)` (distinct).
    - `theta_z_deg`, `theta_x_deg`: angle grids in degrees, `>= 0`, distinct (`theta_x_deg`
      defaults to `theta_z_deg`).
    - `n_shells`: number of the paper's shells per `eps` (`paper_rbar`), used unless `rbar`.
    - `rbar`: explicit shells, the same for every `eps`, each in `(max(eps), 1)`.
    - `periods`, `N`, `M`: whole numbers `>= 1`.
    - `method`: `"exact"` or an integrated method (`"diffrax"`, `"scipy"`), with
      `solver_opts` passed to `mixing.intensity_curve`.

    **Raises:** `ValueError` with a one-line message for every invalid argument.
    """
    from tumbler_ode.core import model

    def floats(seq, name):
        try:
            vals = tuple(float(v) for v in np.atleast_1d(np.asarray(seq, dtype=np.float64)))
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a list of numbers, got {seq!r}") from None
        if not vals:
            raise ValueError(f"{name} must not be empty")
        if len(set(vals)) != len(vals):
            raise ValueError(f"{name} has repeated values: {list(vals)}")
        return vals

    eps_t = floats(eps, "eps")
    for e in eps_t:
        model.check_eps(e)
    tz = floats(theta_z_deg, "theta_z")
    tx = tz if theta_x_deg is None else floats(theta_x_deg, "theta_x")
    for name, vals in (("theta_z_deg", tz), ("theta_x_deg", tx)):
        for v in vals:
            model.check_theta(v, name, unit="deg")
    if rbar is None:
        n_shells = _positive_int(n_shells, "number of shells")
        rb = tuple(paper_rbar(e, n_shells) for e in eps_t)
        for e, r in zip(eps_t, rb, strict=True):
            if r[0] >= 1.0:
                raise ValueError(f"eps = {e:g}: the paper's shells start at eps + 0.1 >= 1")
    else:
        r = floats(rbar, "rbar")
        for e in eps_t:
            bad = [v for v in r if not (e < v < 1.0)]
            if bad:
                raise ValueError(f"rbar must lie in (eps, 1) for every eps; eps = {e:g} "
                                 f"has {bad}")
        rb = tuple(r for _ in eps_t)
    periods = _positive_int(periods, "periods", 2)  # a tau-bias fit needs >= 3 samples
    N = _positive_int(N, "N")
    M = _positive_int(M, "M")
    if method not in STUDY_METHODS:
        raise ValueError(f"unknown method {method!r}: expected one of {STUDY_METHODS}")
    opts = dict(solver_opts or {})
    from tumbler_ode.methods import method_from_name

    if opts and method_from_name(method).is_exact_map:
        raise ValueError(f"method {method!r} takes no solver options, got {sorted(opts)}")
    method_from_name(method, **opts)  # an unknown option: a one-line ValueError
    try:
        json.dumps(opts)
    except TypeError:
        raise ValueError(f"solver options must be numbers or strings, got {opts!r}") from None
    return StudyParams(eps_t, tz, tx, rb, periods, N, M, method, tuple(sorted(opts.items())))


# --------------------------------------------------------------------------------------
# One task (runs on a worker)
# --------------------------------------------------------------------------------------


def task_curves(rbar: Sequence[float], protocol, periods: int, N: int, M: int,
                method=None):
    """Intensity curves of all shells `rbar` of one protocol (a study task).

    The exact map (default): `mixing.intensity_curves_unchecked`, the one compiled kernel
    of every entry point, on all the task's shells at once (a stored curve is bitwise
    identical to `mixing.intensity_curve` of the same run: a run's numbers do not depend on
    the runs beside it); an integrator `Method`: `mixing.intensity_curve` run by run.

    **Returns:** `(I, left_out)`: NumPy arrays of shape `(len(rbar), periods + 1)`.
    """
    from tumbler_ode.analysis import mixing

    rb = np.asarray(rbar, np.float64)
    if method is None or (method.is_exact_map and method.options().get("math") == "fast"):
        return mixing.intensity_curves_unchecked(rb, protocol, periods, N, M)
    curves = [mixing.intensity_curve(float(r), protocol, periods, N=N, M=M, method=method)
              for r in rb]
    return np.stack([c.I for c in curves]), np.stack([c.left_out for c in curves])


def _pin_to_cores(cores) -> bool:
    """Restrict every thread of this process to `cores` (the threads it starts later inherit
    it); False where the platform cannot. XLA sizes its CPU thread pool by the cores this
    affinity allows when its backend starts, and neither `XLA_FLAGS`
    (`--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1`) nor
    `OMP_NUM_THREADS` bounds it: unpinned, two workers on 2 cores each ran two threads.
    `validation/bench_workers.py` measures it (`results/bench_workers.json`, 4 rounds: 8
    tasks on 2 pinned workers in 0.63x the wall time of unpinned workers)."""
    if not hasattr(os, "sched_setaffinity"):
        return False
    try:
        for tid in os.listdir("/proc/self/task"):
            os.sched_setaffinity(int(tid), cores)
    except (OSError, ValueError):
        return False
    return True


def _warm_worker(n_shells, periods, N, M, method, pin=None, dask_worker=None):
    """Compile the task function once in this process (a worker), with the task's shapes;
    first, with `pin` (`{worker name: cores}`, our own LocalCluster), pin the worker to its
    cores so that its XLA thread pool has as many threads as it has cores."""
    if pin and dask_worker is not None and dask_worker.name in pin:
        _pin_to_cores(pin[dask_worker.name])
    if method is None:
        from tumbler_ode.core.protocol import Protocol

        task_curves(np.linspace(0.3, 0.9, n_shells), Protocol.symmetric_deg(0.15, 5.0, 5.0),
                    periods, N, M)
    return os.getpid()


# --------------------------------------------------------------------------------------
# Peak memory of this process and its children
# --------------------------------------------------------------------------------------


class _PeakRSS:
    """Samples the resident memory of this process tree (client, scheduler, workers)."""

    def __init__(self, interval: float = 0.5):
        self.interval, self.peak, self._stop = interval, 0, threading.Event()
        self._thread = None

    def sample(self):
        try:
            import psutil
        except ImportError:  # pragma: no cover - psutil comes with distributed
            return 0
        me = psutil.Process()
        total = 0
        for p in [me, *me.children(recursive=True)]:
            try:
                total += p.memory_info().rss
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                pass
        self.peak = max(self.peak, total)
        return total

    def __enter__(self):
        def loop():
            while not self._stop.wait(self.interval):
                self.sample()

        self.sample()
        self._thread = threading.Thread(target=loop, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.sample()


# --------------------------------------------------------------------------------------
# The study
# --------------------------------------------------------------------------------------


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


#: Default memory limit of each local worker (Dask's format: bytes, "1.5GiB", "auto").
DEFAULT_MEMORY_LIMIT = "1.5GiB"
#: Default address of the local cluster's dashboard: loopback only, a free port.
DEFAULT_DASHBOARD = "127.0.0.1:0"


def _is_loopback(address: str | None) -> bool:
    if address is None:
        return True
    host = str(address).rsplit(":", 1)[0].strip("[]") if ":" in str(address) else str(address)
    return host in ("127.0.0.1", "localhost", "::1") or host.startswith("127.")


def _local_cluster(n_workers, threads_per_worker, memory_limit=DEFAULT_MEMORY_LIMIT,
                   dashboard_address=DEFAULT_DASHBOARD):
    """A `LocalCluster` whose scheduler, workers, nannies and dashboard all listen on
    127.0.0.1 only (the dashboard elsewhere only when `dashboard_address` says so, e.g.
    `"0.0.0.0:8787"`; `None`: no dashboard)."""
    from dask.distributed import LocalCluster

    cores = os.cpu_count() or 1
    if n_workers is None:
        n_workers = cores
    if threads_per_worker is None:
        threads_per_worker = max(1, cores // n_workers)
    env = {"OMP_NUM_THREADS": str(threads_per_worker)}
    # XLA's threads per worker are bounded by pinning each worker to its cores
    # (`_worker_cores`, applied by `_warm_worker`), not by flags (see `_pin_to_cores`).
    # Each task holds one JAX call; dask's own threads stay at 1 per worker so that one
    # worker never runs two tasks (and two XLA thread pools) at once.
    import dask

    # Dask's nannies start workers with MALLOC_TRIM_THRESHOLD_=65536. Setting it at all
    # turns off glibc's dynamic mmap threshold, so every buffer of the kernel's chunked
    # loop above 128 KiB is mmapped and unmapped again and its pages faulted in afresh
    # (`validation/bench_workers.py` with the kernel before its cache-sized blocks: pinned
    # workers with it set took 1.37x the CPU time per task of pinned workers without).
    # The blocked kernel's per-block buffers stay under the 128 KiB threshold, and the
    # setting no longer matters within the scatter (4 rounds: 8 tasks in 5.2 s unset, 5.5 s
    # set); it stays unset for the buffers that do not (larger N, M, other kernels). Unset
    # here (None unsets it in dask's config); a value in this process's environment wins.
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=dashboard_address,
                               env=env, memory_limit=memory_limit,
                               # errors logged by workers being stopped (closed comms)
                               # are shutdown noise; task errors reach the client
                               silence_logs=50)
    pin = _worker_cores(n_workers, threads_per_worker)
    if pin is not None and sorted(cluster.workers) == sorted(pin):
        # pinned by `_warm_worker` (a worker the nanny restarts later is not: it shares
        # the cores unpinned, correct but slower)
        cluster.tumbler_ode_worker_cores = pin
    return cluster


def _worker_cores(n_workers: int, threads_per_worker: int) -> dict | None:
    """`{worker name: cores}` for a LocalCluster of `n_workers` named 0, 1, ...: disjoint
    sets of `threads_per_worker` of the cores this process may use, or None (no pinning)
    when they do not fit or the platform has no affinity."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    avail = sorted(os.sched_getaffinity(0))
    t = int(threads_per_worker)
    if n_workers * t > len(avail):
        return None
    return {i: set(avail[i * t:(i + 1) * t]) for i in range(n_workers)}


def _memory_limit_bytes(memory_limit) -> float | None:
    """A Dask memory limit (`"1.5GiB"`, bytes, `"auto"`; `None` or `"none"`: no limit) in
    bytes. `0` is refused (Dask would read it as "no limit": say `"none"`)."""
    if memory_limit is None or (isinstance(memory_limit, str)
                                and memory_limit.strip().lower() == "none"):
        return None
    if isinstance(memory_limit, str) and memory_limit.strip().lower() == "auto":
        return None
    if isinstance(memory_limit, bool):
        raise ValueError(f"memory_limit must be a size such as '1.5GiB', got {memory_limit!r}")
    if isinstance(memory_limit, int | float):
        v = float(memory_limit)
    else:
        from dask.utils import parse_bytes

        try:
            v = float(parse_bytes(str(memory_limit)))
        except (ValueError, TypeError):
            raise ValueError(f"memory_limit must be a size such as '1.5GiB' or 'auto', got "
                             f"{memory_limit!r}") from None
    if v == 0:
        raise ValueError(f"memory_limit {memory_limit!r}: give a size > 0 such as '1.5GiB', "
                         "'auto', or 'none' for no limit (Dask reads 0 as no limit)")
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"memory_limit must be > 0, got {memory_limit!r}")
    return v


def _dask_memory_limit(memory_limit):
    """The value handed to Dask: `None` for no limit, otherwise as given."""
    return None if _memory_limit_bytes(memory_limit) is None and not (
        isinstance(memory_limit, str) and memory_limit.strip().lower() == "auto") \
        else memory_limit


def check_dashboard_address(address) -> str | None:
    """`None` (no dashboard) or a `host:port` address (`127.0.0.1:0`, `0.0.0.0:8787`,
    `[::1]:8787`, `:8787`) with a port in 0..65535, checked before any cluster starts.

    **Raises:** `ValueError` naming the address."""
    import re

    if address is None:
        return None
    a = str(address).strip()
    m = re.fullmatch(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]*):(\d{1,5})", a)
    if not m or int(m.group(2)) > 65535:
        raise ValueError(f"dashboard address {address!r}: expected 'host:port' (such as "
                         "'127.0.0.1:0' or '0.0.0.0:8787', port 0..65535) or 'none'")
    return a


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


def estimate_study(params: StudyParams, workers: int = 1, runs_done: int = 0):
    """The cost of the runs still to do (`guard.Estimate`): maps, memory (the tasks held at
    once, one per worker, plus the client's copy), disk (the store's arrays, uncompressed)."""
    from tumbler_ode import guard

    todo = params.n_runs - runs_done
    w = max(int(workers), 1)
    mem = task_memory(params) * (w + 1) + (WORKER_BASE_MEMORY * w if w > 1 else 0)
    disk = params.n_runs * (params.periods + 1) * (8 + 4) + params.n_runs * 64
    return guard.Estimate(maps=float(todo) * params.maps_per_run, memory=mem,
                          method=params.method if params.method in ("exact", "diffrax",
                                                                     "scipy") else "exact",
                          # the stated rate is the whole machine's (2 workers or 2 XLA
                          # threads: bench_study), not a worker's
                          disk=disk, workers=1,
                          what=f"{w + 1} task(s) of {params.shape[3]} shells x "
                               f"{params.N**2 * params.M**2} tracers, {params.periods + 1} "
                               "samples of I(n)")


def check_study_cost(params: StudyParams, store, workers: int, local: bool,
                     memory_limit: float | None = None, runs_done: int = 0,
                     allow_large: bool | None = None):
    """Refuse a study that cannot run (`guard.CostError`, with the estimate): one task
    above a local worker's memory limit, the tasks in flight (one per worker, plus the
    client's copy, plus each worker process) above the available memory, the store above
    the free disk space, or the time above `guard.WORK_BUDGET_S` unless `allow_large`.

    **Returns:** the estimate (`estimate_study`)."""
    from tumbler_ode import guard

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


def _store_done_runs(store, params: StudyParams, extend: bool = False) -> tuple[int, str]:
    """`(runs already in the store, status)` without creating or changing anything."""
    path = os.fspath(store)
    if not os.path.exists(path):
        return 0, "new store (created when the study runs)"
    old = _store.read_store_params(path)
    diff = _store._differences(old, params.to_dict())
    if diff and extend:
        import zarr

        _store.extension_map(old, params.to_dict())  # raises if it cannot be extended
        g = zarr.open_group(path, mode="r")
        kept = int((np.asarray(g["fit_status"][...]) >= 0).sum())  # type: ignore[index]  # an Array
        return kept, "existing store (extended to the new grid; finished runs kept)"
    if diff:
        raise ValueError(f"the store {path!r} holds a study with other parameters ("
                         + "; ".join(diff) + "): choose another store, the same "
                         "parameters to resume, or extend=True to grow it")
    import zarr

    g = zarr.open_group(path, mode="r")
    fs = np.asarray(g["fit_status"][...])  # type: ignore[index]  # an Array, not a Group
    return int((fs >= 0).sum()), "existing store (resumed)"


def plan_study(store, params: StudyParams | None = None, n_workers: int | None = None,
               scheduler: str | None = "local", memory_limit=DEFAULT_MEMORY_LIMIT,
               allow_large: bool | None = None) -> str:
    """What `run_study` would do (the text of `tumbler-ode study --dry-run`): runs, tasks,
    maps, memory, disk and time at the stated rate, and whether a real run would be
    refused (`check_study_cost`); creates nothing."""
    from tumbler_ode import guard

    params = study_params() if params is None else params
    done, status = _store_done_runs(store, params)
    local = scheduler not in (None, "none") and "://" not in str(scheduler)
    w = (n_workers or os.cpu_count() or 1) if local else 1
    est = estimate_study(params, w, done)
    try:
        check_study_cost(params, store, w, local, _memory_limit_bytes(memory_limit), done,
                         allow_large)
        verdict = "  a real run would start (within memory, disk and the time budget)"
    except guard.CostError as e:
        verdict = f"  a real run would be refused: {e}"
    S = params.shape[3]
    where = (f"local cluster of {w} worker(s)" if local else
             "in process" if scheduler in (None, "none") else f"the cluster at {scheduler}")
    return "\n".join([
        f"study {os.fspath(store)}: {status}",
        f"  grid: eps {list(params.eps)}, {len(params.theta_z_deg)} x "
        f"{len(params.theta_x_deg)} angle pairs, {S} shells; p = {params.periods}, "
        f"N = {params.N}, M = {params.M}, method {params.method}",
        f"  runs: {params.n_runs} in {params.n_tasks} tasks; {done} done, "
        f"{params.n_runs - done} to run on {where}",
        f"  {est.text()}",
        verdict,
    ])


def _task_on_worker(*args):
    """`task_curves` on a worker, tagged with the process that ran it."""
    return os.getpid(), task_curves(*args)


def _key_of(params_key: str, ix) -> str:
    return f"study-{params_key}-{ix[0]}-{ix[1]}-{ix[2]}"


def run_study(store: str | os.PathLike, params: StudyParams | None = None, *,  # noqa: C901, PLR0915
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
      same parameters, or a smaller grid with `extend=True`).
    - `extend`: grow a store of a smaller grid (new eps, angles or shells; the same
      periods, N, M and method) to `params` (`store.extend_store`): finished runs are
      copied, not recomputed, and a task that gained shells runs only its new shells.
    - `params`: a `StudyParams` (default: the paper's study, `study_params()`).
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
    from tumbler_ode import __version__, guard
    from tumbler_ode.analysis import mixing
    from tumbler_ode.core import model

    t_start = time.perf_counter()
    params = study_params() if params is None else params
    if not isinstance(params, StudyParams):
        raise ValueError("params must be a StudyParams (see study.study_params)")
    max_runs = model.check_optional_int(max_runs, "max_runs", 0)
    n_workers = model.check_optional_int(n_workers, "n_workers", 1)
    threads_per_worker = model.check_optional_int(threads_per_worker, "threads_per_worker", 1)
    mem_limit = _memory_limit_bytes(memory_limit)
    dashboard_address = check_dashboard_address(dashboard_address)
    sched = "none" if scheduler is None else str(scheduler)
    if client is None and sched not in ("local", "none") and "://" not in sched:
        raise ValueError(f"scheduler must be 'local', 'none' or an address like "
                         f"'tcp://host:8786', got {scheduler!r}")
    say = log or (lambda s: None)
    say_warn = warn or say
    guard.check_output(store, "dir", option="store")
    local = client is None and sched == "local"
    w_est = (n_workers or os.cpu_count() or 1) if local else 1
    done_before, _ = _store_done_runs(store, params, extend)
    check_study_cost(params, store, w_est, local, mem_limit, done_before, allow_large)
    pdict = params.to_dict()
    attrs = {"tumbler_ode_version": __version__, "conventions": CONVENTIONS,
             "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    own_cluster = None
    mem = _PeakRSS()

    def start_cluster():
        """The client: our own LocalCluster or a connection to `scheduler` (a failed
        start is one line, a `ValueError`)."""
        nonlocal client, own_cluster
        from dask.distributed import Client

        if sched == "local":
            try:
                own_cluster = _local_cluster(n_workers, threads_per_worker,
                                             _dask_memory_limit(memory_limit),
                                             dashboard_address)
            except (KeyboardInterrupt, ValueError):
                raise
            except Exception as e:  # noqa: BLE001 - Dask's many start failures: one line
                raise ValueError(f"the local Dask cluster failed to start: "
                                 f"{' '.join(str(e).split()) or type(e).__name__}") from None
            client = Client(own_cluster)
            if dashboard_address is not None:
                say(f"dask dashboard: {client.dashboard_link}")
                if not _is_loopback(dashboard_address):
                    say_warn(f"the dashboard listens on {dashboard_address}: anyone who "
                             "can reach this machine can watch the study (no "
                             "authentication)")
        else:
            try:
                client = Client(sched, timeout="10s")
            except OSError as e:
                raise ValueError(f"cannot reach the Dask scheduler {sched!r}: "
                                 f"{' '.join(str(e).split())}") from None
            own_cluster = client  # close our connection at the end

    def close_cluster():
        if own_cluster is None:
            return
        _quiet_dask()  # Dask's shutdown noise (closed comms, timeouts) is not the user's
        try:
            client.close()
        except Exception:  # noqa: BLE001 - the cluster is going away anyway
            pass
        finally:
            if own_cluster is not client:
                try:
                    own_cluster.close()
                except Exception:  # noqa: BLE001
                    pass

    new_store = not os.path.exists(os.fspath(store))
    if new_store and client is None and sched != "none" and max_runs != 0:
        # the scheduler is checked before the store is created (nothing left if it fails)
        with guard.interrupts():
            try:
                start_cluster()
            except BaseException:
                close_cluster()
                raise
    try:
        group, created = _store.create_or_open_store(store, pdict, attrs, extend=extend)
        check = None if created else _store.verify_store(group)
    except BaseException:
        close_cluster()
        raise
    if check is not None and check.bad:
        for line in check.lines()[:20]:
            say_warn(f"store: {line}; recomputed")
        if len(check.bad) > 20:
            say_warn(f"store: and {len(check.bad) - 20} more corrupt or inconsistent tasks; "
                     "recomputed")
        _store.reset_tasks(group, check.bad)
    done = _store.done_mask(group)
    S = params.shape[3]
    finished = np.asarray(group["fit_status"][...]) >= 0  # per run
    # Tasks in a fixed pseudo-random order: a partial store is an unbiased subsample of
    # the study (both eps, all angles), not its first rows.
    order = np.random.default_rng(0).permutation(params.n_tasks)
    flat = np.ravel(~done)
    todo = [tuple(int(v) for v in np.unravel_index(t, done.shape)) for t in order if flat[t]]
    for ix in todo:  # data written but `done` not (interrupted in write_task): redo it all
        if finished[ix].all():
            finished[ix] = False
    skipped = int(finished.sum())
    # shells still to run per task (all of them, except in a task that gained shells)
    pend = {ix: np.flatnonzero(~finished[ix]) for ix in todo}
    if max_runs is not None:
        todo = todo[: -(-max_runs // S) if max_runs else 0]
    say(f"{'created' if created else 'resuming'} {store}: {params.n_runs} runs in "
        f"{params.n_tasks} tasks of {S} shells, {skipped} runs done, "
        f"{sum(len(pend[ix]) for ix in todo)} to run")
    if todo:
        say(estimate_study(params, w_est, skipped).text())

    n_used = 0
    pids: set[int] = set()
    lost: list[str] = []
    computed = 0
    t0 = time.perf_counter()
    bar = None
    method = params.method_object()
    args = (params.periods, params.N, params.M, method)
    key = _store.params_hash(pdict)
    keys = {_key_of(key, ix): ix for ix in todo}

    def persist(ix, res):
        nonlocal computed
        I, left = res
        fit = mixing.fit_tau_bias(I)
        sh = pend[ix]
        _store.write_task(group, ix, I, left, fit, shells=None if len(sh) == S else sh)
        computed += len(sh)
        if bar is not None:
            bar.update(len(sh))

    def task_args(ix) -> tuple[tuple[float, ...], Any]:  # (shells, Protocol)
        ie, iz, ix_ = ix
        rb = tuple(params.rbar[ie][s] for s in pend[ix])
        return (rb, params.protocol(ie, iz, ix_))

    def label(k):
        ix = keys.get(k if isinstance(k, str) else str(k))
        if ix is None:
            return str(k)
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

    subscribed = False
    try:
        with mem, guard.interrupts():
            try:
                if todo and client is None and sched != "none" and own_cluster is None:
                    start_cluster()
                if progress and todo:
                    from tumbler_ode import progress as progress_lines

                    # a bar on a terminal; lines with rate and time left in a log
                    bar = progress_lines.bar(params.n_runs, initial=skipped, unit="run",
                                             desc="study", smoothing=0.05, dynamic_ncols=True)
                t0 = time.perf_counter()
                if not todo:
                    pass
                elif client is None:
                    for ix in todo:
                        persist(ix, task_curves(*task_args(ix), *args))
                    pids.add(os.getpid())
                else:
                    from dask.distributed import as_completed

                    try:
                        client.subscribe_topic("all", on_event)
                        subscribed = True
                    except Exception:  # pragma: no cover - an old scheduler
                        pass
                    pin = getattr(own_cluster, "tumbler_ode_worker_cores", None) \
                        if pin_workers else None
                    workers = client.run(_warm_worker, S, params.periods, params.N,
                                         params.M, method, pin)
                    n_used = len(workers)
                    say(f"{n_used} worker(s) warmed (compiled) in "
                        f"{time.perf_counter() - t0:.1f} s")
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
            finally:
                if bar is not None:
                    bar.close()
                if subscribed:
                    try:
                        client.unsubscribe_topic("all")
                    except Exception:  # pragma: no cover
                        pass
                close_cluster()
    except KeyboardInterrupt as e:
        now = int((np.asarray(group["fit_status"][...]) >= 0).sum())
        raise guard.Interrupted.wrap(
            e, f"after {now} of {params.n_runs} runs ({computed} computed in this call; "
               f"every finished task is in {os.fspath(store)}); rerun the same command to "
               "resume") from None
    t_end = time.perf_counter()
    compute_s = max(t_end - t0, 1e-9)
    maps = computed * params.maps_per_run
    now_done = _store.done_mask(group)
    if now_done.all():
        _store.consolidate(group)
    in_proc = client is None
    summary = StudySummary(str(store), params.n_runs, skipped, computed, bool(now_done.all()),
                           t_end - t_start, compute_s, maps, maps / compute_s if computed else 0.0,
                           mem.peak, 1 if in_proc else n_used, in_proc, len(pids), len(lost))
    say(summary.text())
    return summary


def _quiet_dask() -> None:
    """Silence Dask's and Tornado's loggers for the cluster's shutdown: after an interrupt
    or at the end of a resumed study, closed comms and timed-out reconnections of workers
    being stopped are logged with tracebacks that say nothing about the study."""
    import logging

    for name in ("distributed", "tornado", "asyncio", "distributed.comm",
                 "distributed.nanny", "distributed.worker", "distributed.scheduler",
                 "distributed.client", "distributed.core"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def load_study(store):
    """The study store as an `xarray.Dataset` (see `tumbler_ode.study.store`), verified
    first (a store with corrupt or inconsistent tasks is refused, naming them)."""
    return _store.open_dataset(store)


def study_params_of(store) -> StudyParams:
    """The `StudyParams` recorded in a store."""
    d = _store.read_store_params(store)
    return StudyParams(tuple(d["eps"]), tuple(d["theta_z_deg"]), tuple(d["theta_x_deg"]),
                       tuple(tuple(r) for r in d["rbar"]), d["periods"], d["N"], d["M"],
                       d["method"], tuple(sorted(d["solver_opts"].items())))


__all__ += ["load_study", "study_params_of", "CONVENTIONS"]
