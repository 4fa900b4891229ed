"""`tumbler-ode peclet` in a log (stderr not a terminal): progress lines over the curves of
the sweep, with done/total, the rate and the time left (on a terminal the band sweep draws
its own bar)."""

from __future__ import annotations

import re

from tumbler_ode import cli, progress


def test_peclet_in_a_log_prints_done_total_rate_and_time_left(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv(progress.ENV, "0.05")
    rc = cli.main(["peclet", "--periods", "3", "--pe", "1e2,1e4", "--N", "4", "--M", "2",
                   "--dt", "0.05", "--csv", str(tmp_path / "a.csv"),
                   "--curves", str(tmp_path / "b.csv"), "--no-plot"])
    err = capsys.readouterr().err
    assert rc == 0, err
    lines = [m for m in re.finditer(r"^peclet: (\d)/3 curves \(\d+%\), [0-9.e+-]+ curves/s, "
                                    r"elapsed \d+ s, ~\d+ s left$", err, re.M)]
    assert lines and lines[-1].group(1) == "3", err  # the last line, at the end
    assert err.count("peclet: run ") == 3  # each run still says which it is
    # --no-progress: no lines
    rc = cli.main(["peclet", "--periods", "3", "--pe", "1e2,1e4", "--N", "4", "--M", "2",
                   "--dt", "0.05", "--csv", str(tmp_path / "a.csv"),
                   "--curves", str(tmp_path / "b.csv"), "--no-plot", "--no-progress"])
    assert rc == 0 and "curves/s" not in capsys.readouterr().err
