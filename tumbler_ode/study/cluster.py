"""The Dask cluster of a study: a `LocalCluster` on 127.0.0.1 with workers pinned to their
cores, memory limits and the dashboard address (checked before anything starts).

XLA sizes its CPU thread pool by the cores a process may use when its backend starts, and
no flag bounds it (`XLA_FLAGS`, `OMP_NUM_THREADS`), so each local worker is pinned to its
own cores (`pin_to_cores`, applied by `run.warm_worker`); `validation/bench_workers.py`
measures pinned against unpinned workers (`validation/results/bench_workers.json`).

Dask is the `study` extra, imported where a cluster is started or a size parsed: a study's
parameters, plan and in-process runs need none of it.
"""

from __future__ import annotations

import logging
import os
import re

import numpy as np

__all__ = [
    "DEFAULT_MEMORY_LIMIT",
    "DEFAULT_DASHBOARD",
    "pin_to_cores",
    "is_loopback",
    "local_cluster",
    "worker_cores",
    "memory_limit_bytes",
    "dask_memory_limit",
    "check_dashboard_address",
    "quiet_dask",
    "StudyClient",
]

#: Default memory limit of each local worker (Dask's format: bytes, "1.5GiB", "auto").
DEFAULT_MEMORY_LIMIT = "1.5GiB"
#: Default address of the local cluster's dashboard: loopback only, a free port.
DEFAULT_DASHBOARD = "127.0.0.1:0"


def is_loopback(address: str | None) -> bool:
    """Whether a dashboard address listens on this machine only (`None`: no dashboard)."""
    if address is None:
        return True
    host = str(address).rsplit(":", 1)[0].strip("[]") if ":" in str(address) else str(address)
    return host in ("127.0.0.1", "localhost", "::1") or host.startswith("127.")


def local_cluster(n_workers, threads_per_worker, memory_limit=DEFAULT_MEMORY_LIMIT,
                  dashboard_address=DEFAULT_DASHBOARD):
    """A `LocalCluster` whose scheduler, workers, nannies and dashboard all listen on
    127.0.0.1 only (the dashboard elsewhere only when `dashboard_address` says so, e.g.
    `"0.0.0.0:8787"`; `None`: no dashboard)."""
    import dask  # optional (the study extra)
    from dask.distributed import LocalCluster  # optional (the study extra)

    cores = os.cpu_count() or 1
    if n_workers is None:
        n_workers = cores
    if threads_per_worker is None:
        threads_per_worker = max(1, cores // n_workers)
    env = {"OMP_NUM_THREADS": str(threads_per_worker)}
    # XLA's threads per worker are bounded by pinning each worker to its cores
    # (`worker_cores`, applied by `run.warm_worker`), not by flags (see `pin_to_cores`).
    # Each task holds one JAX call; dask's own threads stay at 1 per worker so that one
    # worker never runs two tasks (and two XLA thread pools) at once.
    #
    # Dask's nannies start workers with MALLOC_TRIM_THRESHOLD_=65536. Setting it at all
    # turns off glibc's dynamic mmap threshold, so every buffer above 128 KiB is mmapped
    # and unmapped again and its pages faulted in afresh; the kernel's per-block buffers
    # stay under that threshold, larger N, M or other kernels' buffers do not
    # (`validation/bench_workers.py` measures both settings). Unset here (None unsets it
    # in dask's config); a value in this process's environment wins.
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", dashboard_address=dashboard_address,
                               env=env, memory_limit=memory_limit,
                               # errors logged by workers being stopped (closed comms)
                               # are shutdown noise; task errors reach the client
                               silence_logs=50)
    pin = worker_cores(n_workers, threads_per_worker)
    if pin is not None and sorted(cluster.workers) == sorted(pin):
        # pinned by `run.warm_worker` (a worker the nanny restarts later is not: it shares
        # the cores unpinned, correct but slower)
        cluster.tumbler_ode_worker_cores = pin
    return cluster


def worker_cores(n_workers: int, threads_per_worker: int) -> dict | None:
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


def memory_limit_bytes(memory_limit) -> float | None:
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
        from dask.utils import parse_bytes  # optional (the study extra)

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


def dask_memory_limit(memory_limit):
    """The value handed to Dask: `None` for no limit, otherwise as given."""
    return None if memory_limit_bytes(memory_limit) is None and not (
        isinstance(memory_limit, str) and memory_limit.strip().lower() == "auto") \
        else memory_limit


def check_dashboard_address(address) -> str | None:
    """`None` (no dashboard) or a `host:port` address (`127.0.0.1:0`, `0.0.0.0:8787`,
    `[::1]:8787`, `:8787`) with a port in 0..65535, checked before any cluster starts.

    **Raises:** `ValueError` naming the address."""
    if address is None:
        return None
    a = str(address).strip()
    m = re.fullmatch(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]*):(\d{1,5})", a)
    if not m or int(m.group(2)) > 65535:
        raise ValueError(f"dashboard address {address!r}: expected 'host:port' (such as "
                         "'127.0.0.1:0' or '0.0.0.0:8787', port 0..65535) or 'none'")
    return a


def pin_to_cores(cores) -> bool:
    """Restrict every thread of this process to `cores` (the threads it starts later inherit
    it); False where the platform cannot. XLA sizes its CPU thread pool by the cores this
    affinity allows when its backend starts, and neither `XLA_FLAGS`
    (`--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1`) nor
    `OMP_NUM_THREADS` bounds it (`validation/bench_workers.py` measures pinned against
    unpinned workers: `validation/results/bench_workers.json`)."""
    if not hasattr(os, "sched_setaffinity"):
        return False
    try:
        for tid in os.listdir("/proc/self/task"):
            os.sched_setaffinity(int(tid), cores)
    except (OSError, ValueError):
        return False
    return True


def quiet_dask() -> None:
    """Silence Dask's and Tornado's loggers for the cluster's shutdown: after an interrupt
    or at the end of a resumed study, closed comms and timed-out reconnections of workers
    being stopped are logged with tracebacks that say nothing about the study."""
    for name in ("distributed", "tornado", "asyncio", "distributed.comm",
                 "distributed.nanny", "distributed.worker", "distributed.scheduler",
                 "distributed.client", "distributed.core"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


class StudyClient:
    """The Dask client of a study: our own `LocalCluster` (`scheduler="local"`), a connection
    to a scheduler address, or a `client` the caller gave (used as it is, never closed).

    `start()` creates it (a failed start is one line, a `ValueError`); `close()` closes
    what `start()` opened (safe to call again); `worker_cores` is the pinning of our own
    LocalCluster's workers (`None` for any other cluster)."""

    def __init__(self, client, scheduler: str, n_workers, threads_per_worker, memory_limit,
                 dashboard_address, say, say_warn):
        self.client = client
        self._own = None
        self._scheduler = scheduler
        self._local = (n_workers, threads_per_worker, memory_limit, dashboard_address)
        self._say, self._say_warn = say, say_warn

    @property
    def started(self) -> bool:
        """Whether `start()` opened a cluster or connection (closed by `close()`)."""
        return self._own is not None

    @property
    def worker_cores(self) -> dict | None:
        return getattr(self._own, "tumbler_ode_worker_cores", None)

    def start(self) -> None:
        from dask.distributed import Client  # optional (the study extra)

        n_workers, threads_per_worker, memory_limit, dashboard_address = self._local
        if self._scheduler == "local":
            try:
                self._own = local_cluster(n_workers, threads_per_worker,
                                          dask_memory_limit(memory_limit), dashboard_address)
            except (KeyboardInterrupt, ValueError):
                raise
            except Exception as e:  # noqa: BLE001 - Dask's many start failures: one line
                raise ValueError(f"the local Dask cluster failed to start: "
                                 f"{' '.join(str(e).split()) or type(e).__name__}") from None
            self.client = Client(self._own)
            if dashboard_address is not None:
                self._say(f"dask dashboard: {self.client.dashboard_link}")
                if not is_loopback(dashboard_address):
                    self._say_warn(f"the dashboard listens on {dashboard_address}: anyone "
                                   "who can reach this machine can watch the study (no "
                                   "authentication)")
        else:
            try:
                self.client = Client(self._scheduler, timeout="10s")
            except OSError as e:
                raise ValueError(f"cannot reach the Dask scheduler {self._scheduler!r}: "
                                 f"{' '.join(str(e).split())}") from None
            self._own = self.client  # close our connection at the end

    def close(self) -> None:
        if self._own is None:
            return
        quiet_dask()  # Dask's shutdown noise (closed comms, timeouts) is not the user's
        try:
            self.client.close()
        except Exception:  # noqa: BLE001 - the cluster is going away anyway
            pass
        finally:
            if self._own is not self.client:
                try:
                    self._own.close()
                except Exception:  # noqa: BLE001
                    pass
            self._own = None
