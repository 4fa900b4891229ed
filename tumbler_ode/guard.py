"""Guards before and around work: output paths, cost estimates, memory, interrupts, progress.

Every long command of `tumbler-ode` goes through these, in this order:

1. `check_output`: an output path is usable (writable, not an existing file where a folder
   is wanted, not inside a non-directory) *before* anything is computed;
2. `Estimate`: what the work costs (single-rotation maps, memory of its buffers, time at a
   stated rate measured by the benchmarks, `RATES`), printed first; `Estimate.refuse_if_too_big`
   refuses work whose buffers cannot fit in the available memory (or disk);
3. `interrupts`: SIGINT and SIGTERM raise `Interrupted` (a `KeyboardInterrupt`) in the main
   thread, so that every command cleans up (temporary folders removed, clusters closed,
   finished work kept) and the CLI exits with 128 + the signal number (130, 143) and one line;
4. `progress_enabled`: tqdm progress on stderr only when asked for and stderr is a terminal.

The bound on work (`parse_count`, `COUNT_MAX`, `WORK_BUDGET_S`, `check_work`): every amount
of work (periods, points, seeds, N, M, workers, grid sizes) is a whole number of at most
`COUNT_MAX`, and work whose estimate exceeds `WORK_BUDGET_S` seconds at the stated rates is
refused before anything is allocated unless the caller says so (`--allow-large` on the
command line, `allow_large=True` in the API, or the `allow_large()` context). Long compiled
calls run through `interruptible`, so that SIGINT/SIGTERM end a command within a fraction of
a second even while one compiled call is still running.
"""

from __future__ import annotations

import contextlib
import dataclasses
import decimal
import functools
import os
import shutil
import signal
import stat
import sys
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "OutputError",
    "CostError",
    "COUNT_MAX",
    "WORK_BUDGET_S",
    "INPUT_FILE_MAX",
    "parse_count",
    "allow_large",
    "large_allowed",
    "check_work",
    "interruptible",
    "check_input_file",
    "Interrupted",
    "interrupts",
    "check_output",
    "available_memory",
    "free_disk",
    "RATES",
    "Estimate",
    "format_bytes",
    "format_seconds",
    "progress_enabled",
]


class OutputError(ValueError):
    """An unusable output path (one line naming the path)."""


class CostError(ValueError):
    """Work refused before it starts: its buffers would not fit, or it would take longer
    than `WORK_BUDGET_S` (one line, with the estimate)."""


# --------------------------------------------------------------------------------------
# The bound on work
# --------------------------------------------------------------------------------------

#: Largest amount of work one option or argument may ask for (periods, points, seeds, N, M,
#: workers, grid cells): beyond it float64 counts lose whole units (2**53 ~ 9e15) and no
#: run finishes (1e15 single-rotation maps take 8 months at the stated exact rate).
COUNT_MAX = 10**15
#: Work whose estimated time (`Estimate.seconds`, at the stated rates `RATES`) exceeds this
#: is refused unless explicitly allowed (`--allow-large`, `allow_large=True`): 12 hours, 13x
#: the paper's whole study (900 s measured with the chunked kernel, 330 s now).
WORK_BUDGET_S = 12 * 3600.0
#: Largest input file (scene) read: a scene is a few kilobytes of TOML.
INPUT_FILE_MAX = 1 << 20

_ALLOW = threading.local()


@contextlib.contextmanager
def allow_large(flag: bool = True):
    """Within the block (this thread), work above `WORK_BUDGET_S` is not refused
    (`check_work`); memory that does not fit still is."""
    prev = getattr(_ALLOW, "on", False)
    _ALLOW.on = bool(flag) or prev
    try:
        yield
    finally:
        _ALLOW.on = prev


def large_allowed() -> bool:
    """Whether an enclosing `allow_large()` allows work above the budget."""
    return bool(getattr(_ALLOW, "on", False))


def parse_count(text, option: str = "", minimum: int | None = 0,
                maximum: int = COUNT_MAX) -> int:
    """A whole number from the user's text: `"200"`, `"1e6"` (exact: `"1.5"`, `"1e-3"`,
    `"nan"` and `"1e308"` are refused), `minimum <= n <= maximum` (`COUNT_MAX`).

    **Raises:** `ValueError` naming `option` and the text as typed.
    """
    lead = f"{option} " if option else ""
    if isinstance(text, bool):
        raise ValueError(f"{lead}expected a whole number, got {text!r}")
    if isinstance(text, int):
        v = text
    else:
        t = str(text).strip().replace("_", "")
        try:
            d = decimal.Decimal(t)
        except decimal.InvalidOperation:
            raise ValueError(f"{lead}expected a whole number, got {text!r}") from None
        if not d.is_finite():
            raise ValueError(f"{lead}expected a whole number, got {text!r}")
        if d.adjusted() > 18:  # beyond any bound: never materialise 1e308 as an int
            raise ValueError(f"{lead}{text!r} is too large: at most {maximum:.3g}")
        if d != d.to_integral_value():
            raise ValueError(f"{lead}expected a whole number, got {text!r}")
        v = int(d)
    if v > maximum:
        raise ValueError(f"{lead}{text!r} is too large: at most {maximum:.3g}")
    if minimum is not None and v < minimum:
        raise ValueError(f"{lead}must be >= {minimum}, got {text!r}")
    return v


# --------------------------------------------------------------------------------------
# Interrupts
# --------------------------------------------------------------------------------------


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM received (a `KeyboardInterrupt`, so every `finally` runs).

    - `signum`: the signal; `exit_code`: `128 + signum` (130 for SIGINT, 143 for SIGTERM);
    - `note`: what was done and what to do next (`"after 3 of 16 runs; rerun the same
      command to resume"`), filled in by the code that knows.
    """

    def __init__(self, signum: int = signal.SIGINT, note: str = ""):
        self.signum = int(signum)
        self.note = note
        super().__init__(self.describe())

    @property
    def name(self) -> str:
        try:
            return signal.Signals(self.signum).name
        except ValueError:  # pragma: no cover
            return f"signal {self.signum}"

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    def describe(self) -> str:
        return f"interrupted ({self.name})" + (f" {self.note}" if self.note else "")

    @classmethod
    def wrap(cls, exc: BaseException, note: str) -> Interrupted:
        """An `Interrupted` with the signal of `exc` (SIGINT for a plain Ctrl-C) and `note`."""
        return cls(getattr(exc, "signum", signal.SIGINT), note)


@contextlib.contextmanager
def interrupts():
    """Within the block, SIGINT and SIGTERM raise `Interrupted(signum)` in the main thread
    (elsewhere: nothing changes). The previous handlers are restored on exit."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    rearm: dict = {"on": False, "missed": None}
    outer = _RECEIVED.get("signum")
    _RECEIVED["signum"] = None
    # the timers that send a signal again: cancelled on exit, so that none fires after the
    # previous handlers (the default one kills the process) are back
    timers: list[threading.Timer] = []

    def handler(signum, frame):
        _RECEIVED["signum"] = signum
        if rearm["on"]:  # inside `unraisable` below: recorded, sent again after it
            rearm["missed"] = signum
            return
        raise Interrupted(signum)

    prev_hook = sys.unraisablehook

    def unraisable(u):
        # The signal arrived while Python ran a callback whose exceptions it ignores (a
        # garbage-collection callback such as JAX's, a finalizer): the Interrupted raised
        # there would be printed as "Exception ignored ..." and lost. Deliver the signal
        # again a moment later, when the main flow runs: the handler then raises there.
        if isinstance(u.exc_value, Interrupted):
            signum = u.exc_value.signum
            # A signal arriving while the timer starts must not raise here (it would be
            # printed with a traceback and lost): the handler records it, and it is sent
            # again (it may be the timer's own signal, when starting the timer thread took
            # longer than its delay on a loaded machine).
            delay = 0.01
            while True:
                rearm["on"], rearm["missed"] = True, None
                try:
                    timer = threading.Timer(delay, os.kill, (os.getpid(), signum))
                    timers.append(timer)
                    timer.start()
                finally:
                    rearm["on"] = False
                if rearm["missed"] is None:
                    return
                signum, delay = rearm["missed"], min(delay * 10, 1.0)
        prev_hook(u)

    prev = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    sys.unraisablehook = unraisable
    try:
        yield
        # The block ended normally although a signal was received: its `Interrupted` was
        # swallowed on the way (by a library that catches every exception, or a callback
        # whose exceptions are dropped). An interrupted command never ends as a success.
        raise_if_interrupted()
    finally:
        for timer in timers:
            timer.cancel()
        sys.unraisablehook = prev_hook
        for s, h in prev.items():
            signal.signal(s, h)
        _RECEIVED["signum"] = outer


#: The signal received inside the innermost `interrupts()` block (None: none yet).
_RECEIVED: dict = {"signum": None}


def raise_if_interrupted() -> None:
    """Raise `Interrupted` if SIGINT/SIGTERM was received inside the current `interrupts()`
    block; nothing otherwise.

    A checkpoint for code that is about to keep a result: if the signal's exception was
    swallowed somewhere below (and the work went on), the result may be incomplete, so it
    is not kept and the interrupt reaches the caller after all."""
    signum = _RECEIVED.get("signum")
    if signum is not None:
        raise Interrupted(signum)


# --------------------------------------------------------------------------------------
# Output paths
# --------------------------------------------------------------------------------------


def _existing_ancestor(p: Path) -> Path:
    a = p
    while not os.path.lexists(a):
        if a.parent == a:
            break
        a = a.parent
    return a


def check_output(path, kind: str = "dir", option: str = "--out") -> Path:
    """Check that `path` can be written, before any computation; return it as a `Path`.

    `kind`: `"dir"` (a folder, created later if missing: it must not be an existing file)
    or `"file"` (a file, overwritten if it exists: it must not be a folder). The nearest
    existing ancestor must be a folder (not a file: "inside a non-directory") where a file
    can be created (probed with a temporary file, removed at once). Nothing is left behind.

    **Raises:** `OutputError` naming `option` and the path.
    """
    if kind not in ("dir", "file"):
        raise ValueError(f"kind must be 'dir' or 'file', got {kind!r}")
    if path is None or str(path) == "":
        raise OutputError(f"{option}: empty path")
    p = Path(path)
    label = f"{option} {str(p)!r}" if option else repr(str(p))
    if kind == "dir" and p.exists() and not p.is_dir():
        raise OutputError(f"{label}: exists and is not a folder")
    if kind == "file" and p.is_dir():
        raise OutputError(f"{label}: is a folder, expected a file path")
    anc = _existing_ancestor(p if kind == "dir" else p.parent)
    if not anc.exists():
        raise OutputError(f"{label}: no existing folder above it")
    if not anc.is_dir():
        raise OutputError(f"{label}: {str(anc)!r} is not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".tumbler-ode-probe-", dir=anc)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"{label}: cannot write in {str(anc)!r} ({e.strerror or e})") \
            from None
    if kind == "file" and p.exists() and not os.access(p, os.W_OK):
        raise OutputError(f"{label}: exists and is not writable")
    return p


# --------------------------------------------------------------------------------------
# Cost estimates
# --------------------------------------------------------------------------------------


def available_memory() -> int:
    """Memory available to new allocations, bytes (`MemAvailable`; cgroup limit if lower)."""
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
                    break
    except OSError:  # pragma: no cover - not Linux
        pass
    if avail is None:  # pragma: no cover
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (OSError, ValueError):
            avail = 1 << 40
    for limit, used in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),):
        try:
            lim = open(limit).read().strip()
            if lim != "max":
                avail = min(avail, int(lim) - int(open(used).read().strip()))
        except (OSError, ValueError):
            pass
    return max(int(avail), 0)


def free_disk(path) -> int:
    """Free bytes on the file system that would hold `path` (its nearest existing ancestor)."""
    try:
        return int(shutil.disk_usage(_existing_ancestor(Path(path).absolute())).free)
    except OSError:  # pragma: no cover
        return 1 << 62


#: Stated rates in single-rotation maps per second (the whole 2-core machine), from the
#: committed benchmarks: the paper's study ran at 1.1e8/s on 2 pinned workers at load
#: 0.9-3.8 (`validation/study/bench_study_paper.json`), the 80-run sweep at 7.7e7/s at load
#: 1.3-2.7 (`validation/study/bench_study.json`), and the exact map of one run in process at
#: 6e7-1.2e8/s (`validation/results/bench_exact.json`); the machine's speed varies 2x within
#: minutes, so 5e7 is used. Integrated: diffrax Tsit5 at
#: rtol 1e-10 with events 2.4e-4 s per half-turn rotation, scipy DOP853 ~1.2e-2 s
#: (`validation/results/bench_integrate.json`). Estimates are orders of magnitude, not
#: promises: longer angles cost the integrators proportionally more. The SDE (diffusion):
#: about 947 us per tracer-period of Fig. 2(b) at dt 0.01 (`results/bench_diffusion.json`,
#: load 4.6-8.4), i.e. ~2e3 single-rotation maps per second; the PWI costs about what the
#: exact map does. The split diffusion scheme (`effects.splitting`) counts tracer-steps, not
#: maps (its rate: `validation/results/bench_diffusion.json`).
RATES = {"exact": 5.0e7, "diffrax": 4.0e3, "scipy": 80.0, "sde": 2.0e3, "pwi": 2.0e7,
         "rigid": 2.0e7, "split": 2.5e6}
#: Fixed start-up cost (compilation) in seconds per method.
OVERHEAD_S = {"exact": 3.0, "diffrax": 30.0, "scipy": 1.0, "sde": 15.0, "pwi": 3.0,
              "rigid": 1.0, "split": 5.0}


def format_bytes(n: float) -> str:
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} EiB"  # pragma: no cover


def format_seconds(s: float) -> str:
    s = float(s)
    if s < 90:
        return f"{s:.2g} s"
    if s < 5400:
        return f"{s / 60:.2g} min"
    if s < 2 * 86400:
        return f"{s / 3600:.3g} h"
    if s < 2 * 365 * 86400:
        return f"{s / 86400:.3g} days"
    return f"{s / (365.25 * 86400):.3g} years"


@dataclasses.dataclass(frozen=True)
class Estimate:
    """The cost of a piece of work, before it starts.

    - `maps`: single-rotation maps of one point (the unit of work);
    - `memory`: bytes of the largest buffers held at once (tracers, curves, trajectories);
    - `disk`: bytes written (upper bound; 0 if negligible);
    - `method`: the method whose stated rate (`RATES`) gives `seconds`;
    - `extra_s`: time not proportional to maps (e.g. printing rows), included in `seconds`;
    - `what`: what the memory is made of (for the refusal message).
    """

    maps: float
    memory: float
    method: str = "exact"
    disk: float = 0.0
    extra_s: float = 0.0
    what: str = ""
    workers: int = 1

    @property
    def rate(self) -> float:
        return RATES.get(self.method, RATES["exact"]) * max(self.workers, 1)

    @property
    def seconds(self) -> float:
        return OVERHEAD_S.get(self.method, 0.0) + self.maps / self.rate + self.extra_s

    def text(self) -> str:
        """One line: maps, memory, (disk,) time and the rate it assumes."""
        disk = f", disk <= {format_bytes(self.disk)}" if self.disk else ""
        par = f" x {self.workers} workers" if self.workers > 1 else ""
        return (f"estimate: {self.maps:.3g} maps, memory ~{format_bytes(self.memory)}{disk}, "
                f"time ~{format_seconds(self.seconds)} (stated rate {RATES.get(self.method, 0):.2g}"
                f" maps/s{par}, {self.method})")

    def refuse_if_too_big(self, option: str = "", memory_available: int | None = None,
                          disk_path=None, memory_limit: float | None = None,
                          allow_large: bool | None = None,
                          override: str = "--allow-large") -> Estimate:
        """Raise `CostError` (with the estimate) when the buffers exceed the available
        memory (or `memory_limit`, e.g. a Dask worker's), or the disk writes the free disk
        space at `disk_path`, or the time exceeds `WORK_BUDGET_S` (unless `allow_large`,
        default: an enclosing `allow_large()`; the message names `override`); return
        `self` otherwise."""
        lead = f"{option}: " if option else ""
        allowed = large_allowed() if allow_large is None else bool(allow_large)
        avail = available_memory() if memory_available is None else int(memory_available)
        lim = avail if memory_limit is None else min(avail, int(memory_limit))
        if self.memory > lim:
            where = "available memory" if memory_limit is None or lim == avail else \
                "worker memory limit"
            what = f" ({self.what})" if self.what else ""
            raise CostError(f"{lead}refused: the buffers{what} need "
                            f"~{format_bytes(self.memory)}, more than the {where} "
                            f"({format_bytes(lim)}); {self.text()}")
        if disk_path is not None and self.disk:
            free = free_disk(disk_path)
            if self.disk > free:
                raise CostError(f"{lead}refused: the output needs up to "
                                f"{format_bytes(self.disk)}, more than the free disk space "
                                f"({format_bytes(free)}); {self.text()}")
        if not allowed and self.seconds > WORK_BUDGET_S:
            raise CostError(f"{lead}refused: ~{format_seconds(self.seconds)} of work, more "
                            f"than the budget of {format_seconds(WORK_BUDGET_S)} "
                            f"(pass {override} to run it anyway); {self.text()}")
        return self


def check_work(maps: float, memory: float, what: str, method: str = "exact",
               allow_large: bool | None = None, override: str = "allow_large=True",
               extra_s: float = 0.0) -> None:
    """The API's bound on work, before any allocation: `CostError` (a `ValueError`, with
    the estimate) when `memory` bytes would not fit in the available memory or the time
    at the stated rate of `method` exceeds `WORK_BUDGET_S` (unless `allow_large`).

    Cheap for small work (the memory is only compared with the machine's above 64 MiB)."""
    est = Estimate(maps=float(maps), memory=float(memory), method=method, extra_s=extra_s)
    allowed = large_allowed() if allow_large is None else bool(allow_large)
    if allowed and memory < 64 * 2**20:
        return
    if not allowed and est.seconds <= WORK_BUDGET_S and memory < 64 * 2**20:
        return
    est.refuse_if_too_big(what, allow_large=allowed, override=override)


# --------------------------------------------------------------------------------------
# Input files
# --------------------------------------------------------------------------------------


def check_input_file(path, what: str = "file", max_bytes: int = INPUT_FILE_MAX) -> Path:
    """Refuse, before reading, an input that is not a regular file (a FIFO, a device such
    as /dev/zero, a folder) or is larger than `max_bytes`; return it as a `Path`.

    **Raises:** `ValueError` naming the file (`OSError`s of a missing file pass through).
    """
    p = Path(path)
    st = os.stat(p)  # FileNotFoundError etc.: the caller's message
    if stat.S_ISDIR(st.st_mode):
        raise ValueError(f"{str(p)!r}: is a folder, expected a {what}")
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO" if stat.S_ISFIFO(st.st_mode) else
                "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else
                "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise ValueError(f"{str(p)!r}: is {kind}, expected a {what} (a regular file)")
    if st.st_size > max_bytes:
        raise ValueError(f"{str(p)!r}: {format_bytes(st.st_size)}, larger than a {what} "
                         f"may be ({format_bytes(max_bytes)})")
    return p


# --------------------------------------------------------------------------------------
# Interruptible compiled calls
# --------------------------------------------------------------------------------------

#: How often (seconds) the main thread looks for signals while a compiled call runs.
POLL_S = 0.05


def interruptible(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """`fn(*args, **kwargs)`, run so that SIGINT/SIGTERM are seen within `POLL_S` while it
    runs.

    One compiled call (an XLA loop of many periods) does not return to Python until it is
    done, so a signal handler of the main thread would wait for it. Here the call runs in
    a daemon thread while the main thread waits in short slices, so that the handler runs
    (and raises `Interrupted` in the main thread, whose `finally` blocks clean up) at once.
    The abandoned call keeps its thread until it ends or the process exits (the CLI exits
    at once after an interrupt). Outside the main thread `fn` is called directly.
    Exceptions of `fn` are raised again in the caller, with their traceback.
    """
    if threading.current_thread() is not threading.main_thread():
        return fn(*args, **kwargs)
    box: dict = {}
    allowed = large_allowed()

    def target():
        try:
            with allow_large(allowed):
                box["v"] = fn(*args, **kwargs)
        except BaseException as e:  # noqa: BLE001 - handed back to the caller
            box["e"] = e

    t = threading.Thread(target=target, name="tumbler-ode-compute", daemon=True)
    t.start()
    while t.is_alive():
        t.join(POLL_S)
    if "e" in box:
        raise box["e"]
    return box["v"]


def interruptible_api(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Decorator for a public function whose work is one long compiled call: called from the
    main thread it runs as `interruptible(fn, ...)`, so that Ctrl-C (a notebook's "interrupt
    kernel", a script's SIGINT) raises `KeyboardInterrupt` at once instead of after the call.

    Called from another thread (inside `interruptible`, a Dask worker) it runs directly.
    The abandoned call finishes in its daemon thread and its result is dropped; a process
    that exits does not wait for it. Not for functions traced by `jax.jit` (tracing state
    is per thread): these are the NumPy-in, result-out entry points.
    """
    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if threading.current_thread() is not threading.main_thread():
            return fn(*args, **kwargs)
        return interruptible(fn, *args, **kwargs)

    wrapper.interruptible = True  # type: ignore[attr-defined]
    return wrapper


# --------------------------------------------------------------------------------------
# Progress
# --------------------------------------------------------------------------------------


def progress_enabled(flag: bool = True, stream=None) -> bool:
    """Progress bars: only when `flag` and the stream (stderr) is a terminal."""
    s = sys.stderr if stream is None else stream
    try:
        return bool(flag) and s.isatty()
    except (AttributeError, ValueError):
        return False
