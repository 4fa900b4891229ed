"""Progress of long work, on a terminal and in a log.

`bar(total, ...)` returns a tqdm bar where one can be drawn (stderr is a terminal, or a
Jupyter kernel runs), else a `LogProgress`: where the output goes to a file or a pipe (a
batch job, `nohup`, CI, a study run in the background) a bar would be one unreadable
line, and silence for minutes tells nothing. `LogProgress` prints one line every
`interval_s` seconds (default 15; `$TUMBLER_ODE_PROGRESS_S`) from a background thread,
whether or not the work has advanced since, and one when it ends (if it took longer than
one interval):

    study: 392/800 runs (49%), 0.83 runs/s, elapsed 7.9 min, ~8.2 min left

The rate is measured over this process's work (runs resumed from a store count as done,
not as speed), and the time left is what remains at that rate: it follows the machine's
real speed, not the stated rates of the estimate. Once work has finished after the first
update, the rate is taken from that update on: the first step also pays the compilation
of its programs (often most of a short sweep's time), which the others do not pay again,
so a rate over the whole elapsed time would overstate the time left (a 40-period sweep
that compiled for 15 s said "~1.7 min left" with 10 s to go). Both objects take
`update(n)` and `close()`, so callers use either without knowing which.
"""

from __future__ import annotations

import os
import sys
import threading
import time

__all__ = ["DEFAULT_INTERVAL_S", "ENV", "LineStream", "LogProgress", "bar", "draws_bars",
           "report"]

#: Seconds between two lines of a `LogProgress` (`$TUMBLER_ODE_PROGRESS_S` overrides).
DEFAULT_INTERVAL_S = 15.0
ENV = "TUMBLER_ODE_PROGRESS_S"


def _interval() -> float:
    try:
        v = float(os.environ.get(ENV, DEFAULT_INTERVAL_S))
    except ValueError:
        return DEFAULT_INTERVAL_S
    return v if v > 0 else DEFAULT_INTERVAL_S


def draws_bars(stream=None) -> bool:
    """Whether a tqdm bar can be drawn: the stream (stderr) is a terminal, or this is a
    Jupyter kernel (tqdm.auto draws a widget there)."""
    s = sys.stderr if stream is None else stream
    try:
        if s.isatty():
            return True
    except (AttributeError, ValueError):
        pass
    return "ipykernel" in sys.modules


def _plural(unit: str) -> str:
    """`run` -> `runs`, `batch` -> `batches` (the units of the lines are English nouns)."""
    return unit + ("es" if unit.endswith(("s", "x", "ch", "sh")) else "s")


def _fmt(s: float) -> str:
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


class LogProgress:
    """Progress as lines in a log: `desc: done/total unit (pct), rate, elapsed, time left`,
    every `interval_s` seconds and at the end (see the module docstring).

    **Arguments:**

    - `total`: the amount of work; `initial`: how much is done already (resumed);
    - `desc`, `unit`: the words of the line; `stream`: where (default stderr);
    - `interval_s`: seconds between lines (default `$TUMBLER_ODE_PROGRESS_S` or 15).
    """

    def __init__(self, total: float, *, desc: str = "", unit: str = "it", initial: float = 0,
                 stream=None, interval_s: float | None = None):
        self.total, self.n, self.initial = float(total), float(initial), float(initial)
        self.desc, self.unit = desc, unit
        self.stream = sys.stderr if stream is None else stream
        self.interval_s = _interval() if interval_s is None else float(interval_s)
        self.t0 = time.perf_counter()
        self.lines = 0
        self._lock = threading.Lock()
        self._first: tuple[float, float] | None = None  # (time, count) at the first update
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._tick, name="tumbler_ode-progress",
                                        daemon=True)
        self._thread.start()

    def _tick(self) -> None:
        while not self._stop.wait(self.interval_s):
            self._print()

    def line(self) -> str:
        """The current line (what is printed)."""
        with self._lock:
            n, total = self.n, self.total
            first = self._first
        now = time.perf_counter()
        el = now - self.t0
        if first is not None and n > first[1] and now > first[0]:
            rate = (n - first[1]) / (now - first[0])  # after the first update (see the doc)
        else:
            rate = (n - self.initial) / el if el > 0 else 0.0
        pct = f" ({100 * n / total:.0f}%)" if total > 0 else ""
        count = f"{n:.0f}/{total:.0f}" if total > 0 else f"{n:.0f}"
        units = _plural(self.unit)
        s = f"{self.desc}: {count} {units}{pct}, "
        if rate > 0 and total <= 0:  # the amount of work is not known: no time left
            s += f"{rate:.3g} {units}/s, elapsed {_fmt(el)}"
        elif rate > 0:
            left = max(total - n, 0.0) / rate
            s += f"{rate:.3g} {units}/s, elapsed {_fmt(el)}, ~{_fmt(left)} left"
        else:
            s += f"elapsed {_fmt(el)}, none finished yet (no rate to estimate the time left)"
        return s

    def _print(self) -> None:
        try:
            print(self.line(), file=self.stream, flush=True)
            self.lines += 1
        except (OSError, ValueError):  # a closed stream never stops the work
            pass

    def update(self, n: float = 1) -> None:
        with self._lock:
            self.n += n
            if self._first is None:
                self._first = (time.perf_counter(), self.n)

    def close(self) -> None:
        """Stop the lines; print the last one if the work took longer than one interval."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=1.0)
        if time.perf_counter() - self.t0 >= self.interval_s:
            self._print()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class LineStream:
    """A text stream that hands every completed line to `fn` (progress lines to a caller's
    log function, e.g. a `log_fn` argument)."""

    def __init__(self, fn):
        self.fn, self.buf = fn, ""

    def write(self, text):
        self.buf += text
        while "\n" in self.buf:
            line, self.buf = self.buf.split("\n", 1)
            self.fn(line)

    def flush(self):
        pass


def bar(total: float, *, desc: str = "", unit: str = "it", initial: float = 0,
        enabled: bool = True, stream=None, **tqdm_kwargs):
    """A progress reporter for `total` units of work, or `None` when not `enabled`: a
    tqdm bar where bars can be drawn (`draws_bars`), else a `LogProgress`. Extra keywords
    go to tqdm."""
    if not enabled:
        return None
    if draws_bars(stream):
        # lazy: tqdm draws bars only on a terminal (heavy to import for nothing)
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=desc, unit=unit, initial=initial, leave=False,
                    **tqdm_kwargs)
    return LogProgress(total, desc=desc, unit=unit, initial=initial, stream=stream)


def report(logger, text: str, loud: bool = False, log_fn=None) -> None:
    """One line about long work (its estimate, how far it got): always to `logger` (a
    `logging.Logger`, at INFO); also to `log_fn` when given, else to stderr when `loud`."""
    logger.info(text)
    if log_fn is not None:
        log_fn(text)
    elif loud:
        print(text, file=sys.stderr, flush=True)
