"""Interrupts (issue 13): SIGINT and SIGTERM end every command with 130 / 143 and one line,
and finished work is kept.

Real signals are sent to real `python -m tumbler_ode.cli` processes once they have printed
that their work started; each test asserts the exit code, the line, and what is on disk.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tumbler_ode import cli, guard, scenes

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "fig2b.toml"


class Proc:
    """A CLI subprocess with its stdout/stderr in files (polled while it runs)."""

    def __init__(self, args, cwd: Path):
        self.out, self.err = cwd / "stdout.txt", cwd / "stderr.txt"
        with open(self.out, "w") as o, open(self.err, "w") as e:
            self.p = subprocess.Popen([sys.executable, "-m", "tumbler_ode.cli", *map(str, args)],
                                      stdout=o, stderr=e, cwd=cwd,
                                      env={**os.environ, "JAX_PLATFORMS": "cpu"})

    def wait_for(self, pred, timeout=120.0, what="condition"):
        t0 = time.time()
        while time.time() - t0 < timeout:
            if pred():
                return
            if self.p.poll() is not None:
                pytest.fail(f"process ended (rc {self.p.returncode}) before {what}: "
                            f"{self.err.read_text()[-2000:]}")
            time.sleep(0.05)
        self.p.kill()
        pytest.fail(f"timeout waiting for {what}")

    def signal(self, sig, timeout=120.0):
        self.p.send_signal(sig)
        try:
            rc = self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            pytest.fail("the process did not end after the signal")
        return rc, self.out.read_text(), self.err.read_text()


def _last_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("tumbler-ode:")]
    assert len(lines) == 1, err
    return lines[0]


# --------------------------------------------------------------------------------------
# In process: the exit code travels through cli.main
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_main_returns_the_interrupt_code(monkeypatch, tmp_path, capsys, signum, code):
    def interrupted(*a, **k):
        raise guard.Interrupted(signum, "after 1 of 3 steps")

    monkeypatch.setattr(scenes, "run_scene", interrupted)
    assert cli.main(["run", str(SCENE), "--out", str(tmp_path / "o")]) == code
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"tumbler-ode: interrupted ({signal.Signals(signum).name}) after 1 of 3 "
                   "steps"]
    # a plain KeyboardInterrupt (Ctrl-C outside the handlers) is 130 as well
    monkeypatch.setattr(scenes, "run_scene", lambda *a, **k: (_ for _ in ()).throw(
        KeyboardInterrupt()))
    assert cli.main(["run", str(SCENE), "--out", str(tmp_path / "o")]) == 130
    assert "interrupted (SIGINT)" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_stale_partial_folders_of_dead_processes_are_removed(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    out = tmp_path / "out"
    stale = out / f".fig2b.partial-{dead.pid}-123"
    stale_old = out / f".fig2b.old-{dead.pid}-456"
    alive = out / f".fig2b.partial-{os.getppid()}-789"  # a live process: kept
    for d in (stale, stale_old, alive):
        d.mkdir(parents=True)
        (d / "intensity.csv").write_text("n,I\n")
    lines = []
    s = scenes.load_scene(SCENE, ["protocol.periods=2", "tracers.N=4", "tracers.M=2",
                                  "outputs.pattern=false", "outputs.poincare=false"])
    scenes.run_scene(s, out, log=lines.append)
    assert not stale.exists() and not stale_old.exists() and alive.exists()
    assert sum("left by an interrupted run" in ln and str(dead.pid) in ln for ln in lines) == 2
    assert json.loads((out / "fig2b" / "manifest.json").read_text())["complete"]


# --------------------------------------------------------------------------------------
# Real signals
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_run_interrupted_leaves_the_old_output_and_no_partial(tmp_path, sig, code):
    out = tmp_path / "out"
    old = out / "fig2b"
    old.mkdir(parents=True)
    (old / "manifest.json").write_text('{"complete": true, "earlier": 1}\n')
    p = Proc(["run", SCENE, "--out", out, "--no-progress"], tmp_path)
    p.wait_for(lambda: any(out.glob(".fig2b.partial-*")), what="the partial folder")
    time.sleep(0.3)
    rc, _, err = p.signal(sig)
    line = _last_line(err)
    assert rc == code, err
    assert line.startswith(f"tumbler-ode: interrupted ({signal.Signals(sig).name}) during "
                           "step "), line
    assert "no output written" in line and "rerun the same command" in line
    assert sorted(x.name for x in out.iterdir()) == ["fig2b"]  # no partial folder left
    assert json.loads((old / "manifest.json").read_text()) == {"complete": True, "earlier": 1}
    assert sorted(x.name for x in old.iterdir()) == ["manifest.json"]


def test_study_sigterm_keeps_finished_runs_and_resumes(tmp_path):
    from tumbler_ode import study
    from tumbler_ode.study import store

    path = tmp_path / "s.zarr"
    args = ["study", path, "--eps", "0.15,0.05", "--theta-z", "5,30", "--theta-x", "30,55",
            "--shells", "2", "--periods", "200", "--N", "14", "--M", "10", "--scheduler",
            "none", "--no-progress"]

    def done():
        if not path.exists():
            return 0
        try:
            return int(store.done_mask(store.create_or_open_store(
                path, store.read_store_params(path))[0]).sum())
        except Exception:
            return 0

    p = Proc(args, tmp_path)
    p.wait_for(lambda: done() >= 1, what="a finished task")
    rc, _, err = p.signal(signal.SIGTERM)
    line = _last_line(err)
    assert rc == 143, err
    m = re.match(r"tumbler-ode: interrupted \(SIGTERM\) after (\d+) of 16 runs .*rerun the "
                 r"same command to resume$", line)
    assert m, line
    k = int(m.group(1))
    assert k == 2 * done() and 2 <= k < 16
    params = study.study_params(eps=[0.15, 0.05], theta_z_deg=[5, 30], theta_x_deg=[30, 55],
                                n_shells=2, periods=200, N=14, M=10)
    s = study.run_study(path, params, scheduler="none", progress=False)
    assert s.runs_skipped == k and s.complete and s.in_process and s.workers == 1


def test_mix_sigint_writes_nothing(tmp_path):
    p = Proc(["mix", "--periods", "3000", "--out", tmp_path / "panel", "--no-progress"],
             tmp_path)
    p.wait_for(lambda: "estimate:" in p.err.read_text(), what="the estimate")
    rc, out, err = p.signal(signal.SIGINT)
    line = _last_line(err)
    assert rc == 130, err
    assert line.startswith("tumbler-ode: interrupted (SIGINT)"), line
    assert not list(tmp_path.glob("panel*"))
    assert "tau" not in out


def test_validate_sigterm_says_what_is_saved(tmp_path):
    out = tmp_path / "report"
    p = Proc(["validate", "--quick", "--only", "chaos", "--out", out,
              "--suite", ROOT / "validation"], tmp_path)
    p.wait_for(lambda: "[validate] val_chaos" in p.out.read_text(), what="the first script")
    time.sleep(0.5)
    rc, _, err = p.signal(signal.SIGTERM, timeout=300)
    line = _last_line(err)
    assert rc == 143, err
    assert re.match(r"tumbler-ode: interrupted \(SIGTERM\) during val_chaos; 0 finished "
                    r"section\(s\) saved in .*; rerun with --resume to reuse them$", line), line
    assert not (out / "report.md").exists()
