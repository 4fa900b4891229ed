"""Progress where the output is not a terminal (`tumbler_ode.progress`): a line every
interval with done/total, the measured rate and the time left; a bar on a terminal."""

from __future__ import annotations

import io
import re
import time

from tumbler_ode import progress


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_log_lines_say_done_total_rate_and_time_left():
    s = io.StringIO()
    p = progress.LogProgress(100, desc="study", unit="run", initial=20, stream=s,
                             interval_s=0.05)
    time.sleep(0.12)  # nothing finished yet: said so, no rate invented
    p.update(30)
    time.sleep(0.12)
    p.close()
    lines = s.getvalue().splitlines()
    assert len(lines) >= 3, lines
    assert "20/100 runs (20%)" in lines[0] and "none finished yet" in lines[0]
    last = lines[-1]
    m = re.search(r"50/100 runs \(50%\), ([0-9.e+]+) runs/s, elapsed \d+ s, ~(\d+) s left", last)
    assert m, last
    rate, left = float(m.group(1)), float(m.group(2))
    # the rate counts only this process's 30 runs, over the time elapsed (~0.25 s)
    assert 30 / 2.0 < rate < 30 / 0.2
    assert abs(left - 50 / rate) <= 1.0
    n = len(lines)
    time.sleep(0.12)
    assert len(s.getvalue().splitlines()) == n  # closed: no more lines


def test_short_work_prints_nothing_and_a_terminal_gets_a_bar():
    s = io.StringIO()
    p = progress.bar(10, desc="x", unit="step", stream=s)
    assert isinstance(p, progress.LogProgress)
    p.update(10)
    p.close()
    assert s.getvalue() == ""  # shorter than one interval
    assert progress.bar(10, enabled=False) is None
    t = _Tty()
    b = progress.bar(10, desc="x", unit="step", stream=t, file=t)
    assert not isinstance(b, progress.LogProgress)
    b.close()


def test_interval_from_the_environment(monkeypatch):
    monkeypatch.setenv(progress.ENV, "0.5")
    q = progress.LogProgress(1, stream=io.StringIO())
    assert q.interval_s == 0.5
    q.close()
    monkeypatch.setenv(progress.ENV, "nonsense")
    p = progress.LogProgress(1, stream=io.StringIO())
    assert p.interval_s == progress.DEFAULT_INTERVAL_S
    p.close()


def test_the_rate_leaves_out_the_first_steps_compilation():
    """The first step pays the compilation: the rate (and so the time left) is measured
    from the first update on, once more work has finished."""
    p = progress.LogProgress(20, desc="sweep", unit="case", stream=io.StringIO(),
                             interval_s=60)
    time.sleep(0.6)  # the first case: compiling
    p.update(1)
    t1 = time.perf_counter()
    assert "1/20 cases" in p.line()  # one update only: the rate over the elapsed time
    for _ in range(4):
        time.sleep(0.02)
        p.update(1)
    steady = 4 / (time.perf_counter() - t1)
    line = p.line()
    p.close()
    m = re.search(r"5/20 cases \(25%\), ([0-9.e+]+) cases/s, elapsed \d+ s, ~(\d+) s left", line)
    assert m, line
    rate = float(m.group(1))
    # over the whole elapsed time it would be 5 / (0.6 + 4 * 0.02) < 7.4 cases/s
    assert rate > 12 and abs(rate - steady) < 0.5 * steady, (rate, steady)
    assert abs(float(m.group(2)) - 15 / rate) <= 1.0


def test_units_are_plural_nouns():
    p = progress.LogProgress(4, desc="sweep", unit="batch", stream=io.StringIO(),
                             interval_s=60)
    p.update(1)
    line = p.line()
    p.close()
    assert "1/4 batches (25%)" in line and "batches/s" in line, line
