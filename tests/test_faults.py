"""The faults of issue 30, one case each: unbounded requests, outputs that misdescribe what
was written, stores that must be verifiable, interrupts, tracebacks, leftovers.

The CLI table runs `cli.main` in this process (the same code path as the console script
without the interpreter start-up) and asserts the exit code, exactly one line on stderr
(estimates, printed first, aside), no "Traceback" and nothing created in the case's folder.
Real signals and Dask clusters run as subprocesses; the slow ones behind the slow marker.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import file_tree

from tumbler_ode import cli, guard
from tumbler_ode.core import exact, model
from tumbler_ode.core.protocol import Protocol

ROOT = Path(__file__).resolve().parents[1]
SCENE = str(ROOT / "scenes" / "fig2b.toml")
P = "0.3,-0.5,0.2"
STUDY = ["--eps", "0.15", "--theta-z", "5,30", "--theta-x", "30,55", "--shells", "2",
         "--periods", "20", "--N", "4", "--M", "2"]

#: (id, argv, exit code, texts the one error line must contain)
CASES = [
    # unbounded requests
    ("map-periods-1e308", ["map", "--point", P, "--periods", "1e308"], 2,
     ["--periods", "'1e308' is too large", "at most 1e+15"]),
    ("map-periods-overflow", ["map", "--point", P, "--periods", "99999999999999999999999"], 2,
     ["--periods", "too large"]),
    ("map-periods-every", ["map", "--point", P, "--periods", "1e12", "--every", "1e11"], 2,
     ["--periods: refused", "budget", "--allow-large", "days"]),
    ("map-periods-fraction", ["map", "--point", P, "--periods", "1e-3"], 2, ["whole number"]),
    ("ftle-periods-1e12", ["ftle", "--periods", "1e12", "--n-phi", "2", "--n-y", "2"], 2,
     ["--periods/--n-phi/--n-y: refused", "--allow-large"]),
    ("periodic-period-1e9", ["periodic-points", "--period", "1e9", "--seeds", "2"], 2,
     ["--period/--seeds: refused"]),
    ("lyapunov-periods-1e12", ["lyapunov", "--periods", "1e12", "--seeds", "1"], 2,
     ["--periods/--seeds: refused", "--allow-large"]),
    ("compare-points-1e9", ["compare", "--points", "1e9"], 2, ["--points/--periods: refused"]),
    ("mix-N-huge", ["mix", "--N", "100000"], 2, ["--N/", "refused"]),
    ("mix-M-huge", ["mix", "--M", "1000000", "--no-plot"], 2, ["--N/--M: refused"]),
    ("study-workers-overflow", ["study", "{tmp}/s.zarr", "--workers", "1e400"], 2,
     ["--workers", "too large"]),
    ("run-dev-zero", ["run", "/dev/zero"], 2, ["/dev/zero", "is a device"]),
    ("run-fifo", ["run", "{tmp}/fifo"], 2, ["fifo", "is a FIFO"]),
    ("run-folder", ["run", "{tmp}"], 2, ["is a folder"]),
    ("run-big-file", ["run", "{tmp}/big.toml"], 2, ["big.toml", "larger than a scene file"]),
    # truthful outputs, the right names
    ("mix-out-empty", ["mix", "--out", ""], 2, ["--out ''", "empty"]),
    ("compare-scipy-dt", ["compare", "--solver", "RK45", "--dt", "0.1"], 2,
     ["--dt", "RK45", "adaptive"]),
    ("compare-dt-rtol", ["compare", "--dt", "0.1", "--rtol", "1e-6"], 2,
     ["--rtol with --dt"]),
    ("run-latin1", ["run", "{tmp}/latin1.toml"], 2, ["latin1.toml", "not a UTF-8"]),
    ("run-binary", ["run", "{tmp}/binary.toml"], 2, ["binary.toml", "not a UTF-8"]),
    ("run-long-name", ["run", SCENE, "--out", "{tmp}/o", "--set", "name=" + "n" * 300], 2,
     ["fig2b.toml: name:", "at most 100"]),
    ("run-newline-name", ["run", SCENE, "--out", "{tmp}/o", "--set", 'name="a\\nb"'], 2,
     ["name:", "newline"]),
    ("study-memory-limit-0", ["study", "{tmp}/s.zarr", "--memory-limit", "0"], 2,
     ["--memory-limit", "'none' for no limit"]),
    ("study-dashboard", ["study", "{tmp}/s.zarr", "--dashboard-address", "not:an:address"], 2,
     ["--dashboard-address", "host:port"]),
    ("study-scheduler-unreachable", ["study", "{tmp}/s.zarr", *STUDY, "--scheduler",
                                     "tcp://127.0.0.1:1", "--no-progress"], 2,
     ["cannot reach the Dask scheduler", "tcp://127.0.0.1:1"]),
    ("study-verify-no-store", ["study", "{tmp}/none.zarr", "--verify"], 2,
     ["no study store"]),
]


@pytest.fixture
def case_dir(tmp_path, monkeypatch):
    d = tmp_path / "case"
    d.mkdir()
    os.mkfifo(d / "fifo")
    (d / "latin1.toml").write_bytes('name = "caf\u00e9"\n'.encode("latin-1"))
    (d / "binary.toml").write_bytes(bytes(range(256)))
    (d / "big.toml").write_bytes(b"# " + b"x" * (guard.INPUT_FILE_MAX + 10) + b"\n")
    monkeypatch.chdir(d)
    return d


def _one_line(err: str) -> str:
    assert "Traceback" not in err, err
    # the estimate and its compilation line come before the work starts
    lines = [ln for ln in err.strip().splitlines()
             if not ln.startswith(("estimate: ", "  compilation: "))]
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("name, argv, code, needles", CASES, ids=[c[0] for c in CASES])
def test_fault_table(name, argv, code, needles, case_dir, capsys):
    before = file_tree(case_dir)
    rc = cli.main([a.replace("{tmp}", str(case_dir)) for a in argv])
    _, err = capsys.readouterr()
    line = _one_line(err)
    assert rc == code, err
    assert line.startswith("tumbler-ode: error: "), line
    for n in needles:
        assert n in line, (n, line)
    assert file_tree(case_dir) == before, file_tree(case_dir) ^ before  # nothing created


def test_the_table_covers_the_issue():
    assert len(CASES) >= 25 and len({c[0] for c in CASES}) == len(CASES)


def test_count_parser():
    assert guard.parse_count("200") == 200 and guard.parse_count("1e6") == 10**6
    assert guard.parse_count(" 1_000 ") == 1000
    for bad, why in (("1.5", "whole number"), ("1e308", "too large"), ("nan", "whole number"),
                     ("inf", "whole number"), ("1e16", "too large"), (True, "whole number"),
                     ("0x10", "whole number")):
        with pytest.raises(ValueError, match=why):
            guard.parse_count(bad, "--n")


def test_study_dry_run_says_a_real_run_would_be_refused(case_dir, capsys):
    assert cli.main(["study", "s.zarr", "--workers", "100000", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "a real run would be refused: study: refused" in out and "100001 task(s)" in out
    assert cli.main(["study", "s.zarr", *STUDY, "--dry-run", "--scheduler", "none"]) == 0
    assert "a real run would start" in capsys.readouterr().out
    assert not (case_dir / "s.zarr").exists()


# --------------------------------------------------------------------------------------
# The API: a ValueError with the estimate before any allocation
# --------------------------------------------------------------------------------------

PR = Protocol.symmetric_deg(0.15, 45.0, 65.0)
PTS = np.array([[0.3, -0.5, 0.2], [0.1, -0.3, 0.4]])


def test_api_bounds():
    from tumbler_ode.analysis import compare, dynamics, mixing, periodic_orbits

    huge = np.broadcast_to(PTS[0], (10**9, 3))  # no memory: a view
    cases = [
        (lambda: exact.trajectory(PTS, PR, 10**9), "more than the available memory"),
        (lambda: exact.period_map(huge, PR, 1), "more than the available memory"),
        (lambda: exact.period_map(PTS, PR, 2**63), "too large: at most 1e+15"),
        (lambda: exact.period_map(PTS, PR, 10**12), "pass allow_large=True"),
        (lambda: mixing.intensity_curve(0.5, PR, 5, N=10**5, M=10), "N = 100000"),
        (lambda: dynamics.lyapunov(PTS, PR, 10**12), "guard.allow_large()"),
        (lambda: periodic_orbits.periodic_orbits(0.5, PR, 10**9, seeds=2), "orbit search"),
        (lambda: periodic_orbits.periodic_orbits(0.5, PR, 2, seeds=10**8), "orbit search"),
        (lambda: compare.compare(huge[:10**8], PR, 1, method="diffrax"), "compare of"),
        (lambda: model.check_int(1e308, "n"), "too large"),
    ]
    for i, (call, needle) in enumerate(cases):
        with pytest.raises(ValueError) as e:
            call()
        assert needle in str(e.value) and "estimate" in str(e.value) or "too large" in \
            str(e.value), (i, str(e.value))
        assert "\n" not in str(e.value)
    # the override lifts the time budget, never the memory bound
    guard.check_work(4e12, 1e3, "x", allow_large=True)
    with guard.allow_large():
        guard.check_work(4e12, 1e3, "x")
        with pytest.raises(guard.CostError, match="memory"):
            exact.trajectory(PTS, PR, 10**9)
    with pytest.raises(guard.CostError, match="budget"):
        guard.check_work(4e12, 1e3, "x")


def test_chunked_maps_are_bitwise_the_one_call(monkeypatch):
    one = np.asarray(exact.period_map(PTS, PR, 700))
    traj = np.asarray(exact.trajectory(PTS, PR, 700))
    monkeypatch.setattr(exact, "CHUNK_PERIODS", 128)  # 6 chunks and a remainder
    assert np.array_equal(np.asarray(exact.period_map(PTS, PR, 700)), one)
    chunked = np.asarray(exact.trajectory(PTS, PR, 700))
    assert chunked.shape == (701, 2, 3) and np.array_equal(chunked, traj)
    assert np.array_equal(chunked[-1], one)


def test_interruptible_returns_raises_and_sees_signals():
    assert guard.interruptible(lambda a, b=1: a + b, 2, b=3) == 5
    with pytest.raises(ZeroDivisionError):
        guard.interruptible(lambda: 1 / 0)
    import threading

    release = threading.Event()
    with pytest.raises(guard.Interrupted) as e, guard.interrupts():
        threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
        guard.interruptible(release.wait)  # a call that does not return to Python
    # the signal ended the wait while the call was still blocked
    assert e.value.exit_code == 143 and not release.is_set()
    release.set()


def test_signal_while_the_unraisable_hook_rearms_is_sent_again(monkeypatch, capsys):
    import threading
    import types

    real = threading.Timer
    calls = []

    class RacyTimer(real):  # the first timer fires while start() still waits
        def start(self):
            calls.append(self.interval)
            if len(calls) == 1:
                os.kill(os.getpid(), signal.SIGTERM)
                for _ in range(1000):  # the handler runs at a bytecode boundary in here
                    pass
            super().start()

    monkeypatch.setattr(threading, "Timer", RacyTimer)
    with pytest.raises(guard.Interrupted) as e, guard.interrupts():
        sys.unraisablehook(types.SimpleNamespace(exc_value=guard.Interrupted(signal.SIGTERM),
                                                 exc_type=guard.Interrupted))
        time.sleep(5)  # the re-sent signal raises here, in the main flow
    assert e.value.signum == signal.SIGTERM and len(calls) >= 2 and calls[1] > calls[0]
    assert "Traceback" not in capsys.readouterr().err


def test_interruptible_api_ends_a_blocked_call_at_ctrl_c():
    import threading

    release, threads = threading.Event(), []

    @guard.interruptible_api
    def long_call(x, *, y=0):
        """One long compiled call."""
        threads.append(threading.current_thread().name)
        release.wait()
        return x + y

    assert long_call.__doc__ == "One long compiled call." and long_call.interruptible
    # Python's own SIGINT handler (a notebook's), whatever an earlier test left; the safety
    # timer ends the call if the signal never comes, so that a failure cannot hang
    prev = signal.signal(signal.SIGINT, signal.default_int_handler)
    safety = threading.Timer(30.0, release.set)
    try:
        safety.start()
        threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT)).start()
        with pytest.raises(KeyboardInterrupt):
            long_call(1, y=2)
        assert not release.is_set() and threads == ["tumbler-ode-compute"]
    finally:
        signal.signal(signal.SIGINT, prev)
        safety.cancel()
        release.set()
    box = {}
    t = threading.Thread(target=lambda: box.update(v=long_call(1, y=2)))
    t.start()
    t.join(10)
    assert box == {"v": 3} and threads[-1] != "tumbler-ode-compute"  # other threads: direct


def test_the_long_api_entry_points_are_interruptible():
    """The NumPy-in entry points whose work is one long compiled call end at Ctrl-C
    (`guard.interruptible_api`; its behaviour is the test above)."""
    from tumbler_ode.analysis import compare, dynamics, ftle, islands, periodic_orbits

    for f in (compare.compare, dynamics.lyapunov, dynamics.lyapunov_3d,
              ftle.ftle_field, ftle.regular_fraction,
              islands.islands, periodic_orbits.periodic_orbits):
        assert getattr(f, "interruptible", False), f.__qualname__


def _swallowing(signum):
    """Work during which a signal arrives and a library swallows its exception."""
    try:
        os.kill(os.getpid(), signum)
        for _ in range(10_000):  # the handler runs (and raises) at a bytecode boundary
            pass
        time.sleep(0.05)
    except BaseException:  # noqa: BLE001 - the swallowing library
        pass
    return "a result"


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_swallowed_signal_still_ends_the_block_as_interrupted(signum):
    with pytest.raises(guard.Interrupted) as e, guard.interrupts():
        assert _swallowing(signum) == "a result"
    assert e.value.signum == signum
    guard.raise_if_interrupted()  # outside the block: nothing pending
    with guard.interrupts():  # a new block starts clean
        guard.raise_if_interrupted()


def test_the_validation_harness_keeps_no_section_after_a_swallowed_signal(tmp_path,
                                                                          monkeypatch):
    import harness as V  # validation/ is on sys.path (tests/conftest.py)

    ran = []

    def script(name, mode, out):
        ran.append(name)
        _swallowing(signal.SIGTERM)
        return dict(name=name, checks=[], wall_s=0.0)

    monkeypatch.setattr(V, "run_script", script)
    with pytest.raises(guard.Interrupted) as e, guard.interrupts():
        V.run_validation("quick", tmp_path / "rep", only=["chaos"], external=False,
                         log=lambda *a: None)
    assert ran == ["val_chaos"] and e.value.signum == signal.SIGTERM
    assert "0 finished section(s)" in e.value.note
    assert not list((tmp_path / "rep").glob("sections/*.json"))


# --------------------------------------------------------------------------------------
# Scenes: leftovers, formats
# --------------------------------------------------------------------------------------


@pytest.mark.slow
def test_scene_symlink_output_and_duplicate_formats(tmp_path):
    from tumbler_ode import scenes

    other = tmp_path / "other"
    other.mkdir()
    (other / "manifest.json").write_text('{"complete": true}\n')  # an earlier output
    out = tmp_path / "out"
    out.mkdir()
    (out / "fig2b").symlink_to(other)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / f".fig2b.old-{dead.pid}-1").symlink_to(other)  # left by a killed run
    dup = scenes.load_scene(SCENE, ["outputs.pattern.formats=['png','pdf','png']"])
    assert dup.data["outputs"]["pattern"]["formats"] == ("png", "pdf")  # each once
    s = scenes.load_scene(SCENE, ["protocol.periods=2", "tracers.N=4", "tracers.M=2",
                                  "outputs.pattern=false", "outputs.poincare=false"])
    res = scenes.run_scene(s, out)
    files = json.loads((out / "fig2b" / "manifest.json").read_text())["files"]
    assert len(files) == len(set(files)) and "manifest.json" in files
    assert sorted(p.name for p in out.iterdir()) == ["fig2b"]  # no .old-* symlink left
    assert not (out / "fig2b").is_symlink() and res.directory == out / "fig2b"
    assert sorted(p.name for p in other.iterdir()) == ["manifest.json"]  # left intact


# --------------------------------------------------------------------------------------
# Verifiable stores
# --------------------------------------------------------------------------------------


def test_store_verify_finds_names_and_recomputes_exactly_the_damaged_tasks(tmp_path, capsys):
    import zarr

    from tumbler_ode.study import run as study
    from tumbler_ode.study import store

    path = tmp_path / "s.zarr"
    params = study.study_params(eps=[0.15], theta_z_deg=[5, 30], theta_x_deg=[30, 55],
                                n_shells=2, periods=20, N=4, M=2)
    study.run_study(path, params, scheduler="none", progress=False)
    clean = {n: np.asarray(zarr.open_group(str(path))[n][...]) for n in store.TASK_ARRAYS}
    assert store.verify_store(path).summary().startswith("4 tasks: 4 ok, 0 missing")
    # task (0,1,0): a chunk overwritten with random bytes; task (0,0,1): one value changed
    # without its checksum; task (0,1,1): marked done with a run missing
    chunk = path / "I" / "c" / "0" / "1" / "0" / "0" / "0"
    chunk.write_bytes(np.random.default_rng(1).bytes(chunk.stat().st_size))
    g = zarr.open_group(str(path), mode="r+")
    v = np.asarray(g["tau"][0, 0, 1])
    v[0] += 1e-9
    g["tau"][0, 0, 1] = v
    fs = np.asarray(g["fit_status"][0, 1, 1])
    fs[1] = -1
    g["fit_status"][0, 1, 1] = fs
    rep = store.verify_store(path)
    assert rep.corrupt == [(0, 0, 1), (0, 1, 0)] and rep.inconsistent == [(0, 1, 1)]
    assert "chunk I/c/0/1/0/0/0 cannot be read" in rep.why[(0, 1, 0)]
    assert "checksum" in rep.why[(0, 0, 1)]
    assert cli.main(["study", str(path), "--verify"]) == 1
    out = capsys.readouterr().out
    assert "corrupt: task (eps 0.15, theta_z 30, theta_x 30): chunk I/c/0/1/0/0/0" in out
    assert "4 tasks: 1 ok, 0 missing, 2 corrupt, 1 inconsistent" in out
    with pytest.raises(ValueError, match="2 corrupt and 1 inconsistent"):
        study.load_study(path)
    assert cli.main(["study-plot", str(path), "--out", str(tmp_path / "rep")]) == 2
    assert "corrupt" in capsys.readouterr().err
    warned: list[str] = []
    s = study.run_study(path, params, scheduler="none", progress=False, warn=warned.append)
    assert s.runs_computed == 6 and s.runs_skipped == 2 and s.complete
    assert sum("recomputed" in w for w in warned) == 3
    again = zarr.open_group(str(path))
    for n in store.TASK_ARRAYS:  # bitwise the clean store
        assert np.array_equal(np.asarray(again[n][...]), clean[n], equal_nan=True), n
    assert not store.verify_store(path).bad
    assert cli.main(["study", str(path), "--verify"]) == 0


# --------------------------------------------------------------------------------------
# Real signals
# --------------------------------------------------------------------------------------

LONG = {
    "lyapunov": ["lyapunov", "--periods", "1e12", "--seeds", "1", "--allow-large"],
    "ftle": ["ftle", "--periods", "1e12", "--n-phi", "2", "--n-y", "2", "--allow-large"],
    "periodic-points": ["periodic-points", "--period", "100000000", "--seeds", "2",
                        "--allow-large"],
    "map": ["map", "--point", P, "--periods", "1e12", "--every", "1e11", "--allow-large"],
    "compare": ["compare", "--points", "4", "--periods", "1000000", "--allow-large"],
}


def _wait_for(p, path, needle, err, polls=6000):
    """Poll `path` until it holds `needle` while the process `p` runs. A process that ends
    first fails the test with its stderr; one that never gets there (a hang guard of
    `polls` x 50 ms, not a speed target) is killed and fails it too."""
    for _ in range(polls):
        if needle in path.read_text():
            return
        if p.poll() is not None:
            pytest.fail(f"ended (rc {p.returncode}) before {needle!r}: {err.read_text()}")
        time.sleep(0.05)
    p.kill()
    pytest.fail(f"no {needle!r} after {polls} polls: {err.read_text()}")


def _signal_mid_run(tmp_path, argv, sig, after=2.0):
    err = tmp_path / f"err-{sig}.txt"
    with open(err, "w") as e:
        p = subprocess.Popen([sys.executable, "-m", "tumbler_ode.cli", *argv], cwd=tmp_path,
                             stdout=subprocess.DEVNULL, stderr=e,
                             env={**os.environ, "JAX_PLATFORMS": "cpu"})
    _wait_for(p, err, "estimate:", err)
    time.sleep(after)  # compiling or computing: one compiled call that does not return
    assert p.poll() is None, err.read_text()
    p.send_signal(sig)
    t1 = time.time()
    try:
        rc = p.wait(30)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail(f"{argv[0]}: still running 30 s after {sig!r}")
    return rc, time.time() - t1, err.read_text()


def _assert_interrupted(rc, dt, err, sig):
    line = _one_line(err)
    assert rc == 128 + sig, err
    assert line.startswith(f"tumbler-ode: interrupted ({signal.Signals(sig).name})"), line
    assert dt < 5.0, dt  # about a second, with margin for a loaded machine


def test_lyapunov_ends_at_sigterm(tmp_path):
    rc, dt, err = _signal_mid_run(tmp_path, LONG["lyapunov"], signal.SIGTERM)
    _assert_interrupted(rc, dt, err, signal.SIGTERM)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("cmd", sorted(LONG))
def test_long_commands_end_at_both_signals(tmp_path, cmd, sig):
    rc, dt, err = _signal_mid_run(tmp_path, LONG[cmd], sig)
    _assert_interrupted(rc, dt, err, sig)


@pytest.mark.slow
def test_mix_out_folder_writes_inside_and_says_so(tmp_path):
    p = subprocess.run([sys.executable, "-m", "tumbler_ode.cli", "mix", "--periods", "4",
                        "--N", "4", "--M", "2", "--pattern-periods", "2", "--pattern-M", "2",
                        "--poincare-periods", "4", "--out", "."], cwd=tmp_path,
                       capture_output=True, text=True, env={**os.environ,
                                                            "JAX_PLATFORMS": "cpu"})
    assert p.returncode == 0, p.stderr
    stem = "mix_tz45_tx65_R0.5_eps0.15"
    assert f"--out names a folder: the panel is written as ./{stem}.png" in p.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == [f"{stem}.pdf", f"{stem}.png"]
    assert (tmp_path / f"{stem}.pdf").read_bytes().startswith(b"%PDF")
    assert f"wrote {stem}.png" in p.stdout and f"wrote {stem}.pdf" in p.stdout


@pytest.mark.slow
def test_corrupted_compile_cache_is_one_line(tmp_path):
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "TUMBLER_ODE_COMPILE_CACHE": str(tmp_path)}
    argv = [sys.executable, "-m", "tumbler_ode.cli", "map", "--point", P, "--periods", "2"]
    first = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    for f in tmp_path.iterdir():
        if f.is_file() and f.name.endswith("-cache"):
            f.write_bytes(os.urandom(200))
    again = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=tmp_path)
    assert again.returncode == 0 and again.stdout == first.stdout
    lines = [ln for ln in again.stderr.splitlines()
             if not ln.startswith(("estimate: ", "  compilation: "))]
    assert len(lines) == 1 and "compile-cache entry could not be read" in lines[0], again.stderr


@pytest.mark.slow
def test_study_local_cluster_sigint_and_resume_without_traceback(tmp_path):
    path = tmp_path / "s.zarr"
    argv = ["study", str(path), "--eps", "0.15,0.05", "--theta-z", "5,30", "--theta-x",
            "30,55", "--shells", "2", "--periods", "200", "--N", "14", "--M", "10",
            "--workers", "2", "--no-progress"]
    err = tmp_path / "err.txt"
    out = tmp_path / "out.txt"
    with open(err, "w") as e, open(out, "w") as o:
        p = subprocess.Popen([sys.executable, "-m", "tumbler_ode.cli", *argv], stdout=o,
                             stderr=e, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    _wait_for(p, out, "warmed", err)
    time.sleep(0.4)
    p.send_signal(signal.SIGINT)
    assert p.wait(60) == 130
    assert "Traceback" not in err.read_text(), err.read_text()
    again = subprocess.run([sys.executable, "-m", "tumbler_ode.cli", *argv],
                           capture_output=True, text=True,
                           env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert again.returncode == 0, again.stderr
    assert "Traceback" not in again.stderr, again.stderr
    assert "16/16 in the store" in again.stdout
