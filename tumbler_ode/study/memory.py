"""Peak resident memory of this process and its children (client, scheduler, workers),
sampled in a background thread while a study runs (`run.StudySummary.peak_rss_bytes`)."""

from __future__ import annotations

import threading

__all__ = ["PeakRSS"]


class PeakRSS:
    """Samples the resident memory of this process tree (client, scheduler, workers)."""

    def __init__(self, interval: float = 0.5):
        self.interval, self.peak, self._stop = interval, 0, threading.Event()
        self._thread = None

    def sample(self):
        try:
            import psutil  # optional: installed with distributed (the study extra)
        except ImportError:  # pragma: no cover - psutil comes with distributed (study extra)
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
