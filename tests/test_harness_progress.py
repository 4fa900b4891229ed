"""Progress of the validation scripts (`harness.sweep`, `harness.steps`): where the output
is not a terminal, a line every interval with done/total, the measured rate and the time
left, from a standalone script and from a section run by the harness; a script that
raises in the middle of a sweep leaves no line coming."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import harness as V  # validation/ is on sys.path (tests/conftest.py)

ROOT = Path(__file__).resolve().parents[1]
V_ENV = "TUMBLER_ODE_PROGRESS_S"

#: A line of `tumbler_ode.progress.LogProgress` with a rate and a time left.
LINE = re.compile(r"^(?P<desc>.+): (?P<n>\d+)/(?P<total>\d+) (?P<unit>\w+)s \(\d+%\), "
                  r"(?P<rate>[0-9.e+-]+) (?P=unit)s/s, elapsed \d+ s, ~\d+ s left$")

_SCRIPT = '''
import sys, time
import harness as V


def run(mode, out):
    part = V.steps(2, "val_fake: parts", unit="part")
    for i in V.sweep(range(6), "val_fake: cases"):
        time.sleep(0.12)
        if i == {fail_at}:
            raise RuntimeError("broken on purpose")
    part.update(2)
    part.close()
    return V.section("val_fake", "fake", mode, ["done"], figures=[], checks=[],
                     regression={{}}, numbers={{}})


if __name__ == "__main__":
    run("quick", None)
    print("finished", flush=True)
'''


def _lines(text: str, desc: str) -> list[re.Match]:
    return [m for m in map(LINE.match, text.splitlines()) if m and m["desc"] == desc]


def test_a_standalone_script_in_a_log_prints_done_total_rate_and_time_left(tmp_path):
    script = tmp_path / "val_fake.py"
    script.write_text(_SCRIPT.format(fail_at=-1))
    log = tmp_path / "log.txt"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "validation")]),
           V_ENV: "0.2"}
    with open(log, "w") as f:  # stdout and stderr to a file: not a terminal
        r = subprocess.run([sys.executable, str(script)], stdout=f, stderr=subprocess.STDOUT,
                           env=env, cwd=tmp_path, timeout=120)
    text = log.read_text()
    assert r.returncode == 0, text
    lines = _lines(text, "val_fake: cases")
    assert len(lines) >= 2, text
    assert all(m["total"] == "6" and m["unit"] == "case" for m in lines)
    assert lines[-1]["n"] == "6" and float(lines[-1]["rate"]) > 0  # the last line at the end
    assert text.rstrip().endswith("finished")


def test_a_section_reports_its_sweep_and_a_crash_stops_the_lines(tmp_path, monkeypatch,
                                                                  capfd):
    (tmp_path / "val_fake.py").write_text(_SCRIPT.format(fail_at=3))
    monkeypatch.setattr(V, "VALIDATION_DIR", tmp_path)
    monkeypatch.setenv(V_ENV, "0.1")
    res = V.run_script("val_fake", "quick", tmp_path / "out")
    assert [c["passed"] for c in res["checks"]] == [False]  # the crash, reported
    assert "broken on purpose" in res["markdown"]
    err = capfd.readouterr().err
    lines = _lines(err, "val_fake: cases")
    assert lines and int(lines[-1]["n"]) <= 4, err  # it got as far as the 4th case
    assert V._OPEN_PROGRESS == []
    time.sleep(0.35)  # three intervals: a reporter left open would have printed again
    assert "val_fake" not in capfd.readouterr().err  # the parts' reporter too


def test_steps_left_open_are_closed_and_short_work_prints_nothing(capfd, monkeypatch):
    monkeypatch.setenv(V_ENV, "0.1")
    p = V.steps(3, "val_fake: parts", unit="part")
    p.update(1)
    time.sleep(0.25)
    assert V.close_progress() == 1 and V._OPEN_PROGRESS == []
    lines = _lines(capfd.readouterr().err, "val_fake: parts")
    assert lines and lines[-1]["n"] == "1" and lines[-1]["total"] == "3"
    time.sleep(0.25)
    assert capfd.readouterr().err == ""
    # a sweep that ends within one interval says nothing; one left by `break` is closed
    assert list(V.sweep([1, 2], "quick")) == [1, 2]
    for _ in V.sweep(range(5), "broken off"):
        break
    assert V._OPEN_PROGRESS == [] and capfd.readouterr().err == ""


def test_the_long_scripts_report_their_sweeps():
    """Every validation, benchmark and figure script whose full mode takes longer than
    ~30 s reports through the harness (val_never_silent, val_diffusion, val_pwi and the
    diffusion and PWI benchmarks belong to other work; val_segregation and
    fig_model_orbits take under 30 s)."""
    long_ = ["val_work_precision", "val_convergence", "val_hard_cases", "val_chaos",
             "val_dynamics_orbits", "val_islands", "val_paper", "bench_exact",
             "bench_integrate", "bench_study", "bench_workers", "bench_segregation",
             "bench_split", "bench_closure", "bench_compile", "bench_gpu", "fig_volume",
             "fig_peclet_band", "fig_segregation_islands", "fig_dynamics", "check_install"]
    quiet = [n for n in long_ if not re.search(r"V\.(sweep|steps)\(",
                                               (ROOT / "validation" / f"{n}.py").read_text())]
    assert quiet == []


def test_the_suite_counts_sections_and_one_section_leaves_it_to_its_script(
        tmp_path, monkeypatch, capfd):
    for name in ("val_fake", "val_fake2"):
        (tmp_path / f"{name}.py").write_text(_SCRIPT.format(fail_at=-1).replace(
            '"val_fake: cases"', f'"{name}: cases"'))
    monkeypatch.setattr(V, "VALIDATION_DIR", tmp_path)
    monkeypatch.setattr(V, "SCRIPTS", ("val_fake", "val_fake2"))
    monkeypatch.setenv(V_ENV, "0.2")
    res = V.run_validation("quick", tmp_path / "two", external=False, log=lambda *a: None)
    assert res["failed"] == []
    err = capfd.readouterr().err
    sections = [m for m in map(LINE.match, err.splitlines())
                if m and m["desc"].startswith("validate (")]
    assert sections and sections[-1]["n"] == "2" and sections[-1]["total"] == "2", err
    assert _lines(err, "val_fake: cases") and _lines(err, "val_fake2: cases")
    V.run_validation("quick", tmp_path / "one", only=["val_fake"], log=lambda *a: None)
    err = capfd.readouterr().err
    assert _lines(err, "val_fake: cases") and "validate (" not in err
