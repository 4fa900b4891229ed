"""The parametric study: Dask execution, the resumable zarr store, figures and findings.

Tiny sweeps (2 eps x 2 x 2 angles x 2 shells, 5 periods, N = 4, M = 3) on a real
LocalCluster (2 worker processes, shared by the module), on 1 worker and in process;
the store must be the same bit for bit whatever executes it, a cell must equal
`mixing.intensity_curve`, and a resumed sweep must equal an uninterrupted one.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import TINY_STUDY, tiny_study_store

xr = pytest.importorskip("xarray")
pytest.importorskip("zarr")
pytest.importorskip("dask.distributed")

from tumbler_ode import cli, study  # noqa: E402
from tumbler_ode.analysis import mixing  # noqa: E402
from tumbler_ode.core.protocol import Protocol  # noqa: E402
from tumbler_ode.methods import method_from_name  # noqa: E402
from tumbler_ode.study import cluster as study_cluster  # noqa: E402
from tumbler_ode.study import plots as study_plots  # noqa: E402
from tumbler_ode.study import run, store  # noqa: E402

TINY = TINY_STUDY


@pytest.fixture(scope="module")
def params():
    return study.study_params(**TINY)


@pytest.fixture(scope="module")
def client():
    from dask.distributed import Client

    cluster = study_cluster.local_cluster(2, 1)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def reference_store(tmp_path_factory, params):
    """The tiny sweep, uninterrupted, in process (no cluster)."""
    path = tmp_path_factory.mktemp("study") / "ref.zarr"
    s = tiny_study_store(path, params)
    assert s.complete and s.runs_computed == params.n_runs == 16
    return path


def _science(path):
    """The store as a Dataset without the creation time stamp."""
    ds = study.load_study(path).load()
    ds.attrs.pop("created_utc")
    return ds


def test_store_opens_in_xarray(reference_store, params):
    ds = xr.open_zarr(str(reference_store), consolidated=False)
    assert dict(ds.sizes) == {"eps": 2, "theta_z_deg": 2, "theta_x_deg": 2, "shell": 2,
                              "period": 6}
    assert ds["I"].dims == ("eps", "theta_z_deg", "theta_x_deg", "shell", "period")
    assert ds["rbar"].dims == ("eps", "shell")
    np.testing.assert_allclose(ds["rbar"].values, [[0.25, 0.95], [0.15, 0.95]])
    assert bool(ds["done"].all())
    # even N: every bin starts all gray or all black (MODEL.md), so I(0) = 1 exactly
    assert np.all(ds["I"].values[..., 0] == 1.0)
    assert ds["fit_status"].dtype == np.int8 and ds["left_out"].dtype == np.int32
    assert store.read_store_params(reference_store) == params.to_dict()
    assert study.study_params_of(reference_store) == params


def test_two_workers_give_the_same_store(reference_store, params, client, tmp_path):
    s = study.run_study(tmp_path / "two.zarr", params, client=client, progress=False)
    assert s.workers == 2 and s.complete and s.runs_computed == 16
    assert s.maps == 16 * params.maps_per_run and s.peak_rss_bytes > 0
    xr.testing.assert_identical(_science(tmp_path / "two.zarr"), _science(reference_store))


def test_scheduler_address_gives_the_same_store(reference_store, params, client, tmp_path):
    """`scheduler=ADDRESS` (`--scheduler tcp://...`): the same study on an existing cluster."""
    address = client.scheduler.address
    assert address.startswith("tcp://")
    s = study.run_study(tmp_path / "addr.zarr", params, scheduler=address, progress=False)
    assert s.workers == 2 and s.complete
    xr.testing.assert_identical(_science(tmp_path / "addr.zarr"), _science(reference_store))
    assert len(client.scheduler_info()["workers"]) == 2  # the cluster is left running


def test_one_worker_gives_the_same_store(reference_store, params, tmp_path):
    s = study.run_study(tmp_path / "one.zarr", params, scheduler="local", n_workers=1,
                        progress=False)
    assert s.workers == 1 and s.complete
    xr.testing.assert_identical(_science(tmp_path / "one.zarr"), _science(reference_store))


def test_cell_equals_intensity_curve(reference_store):
    ds = study.load_study(reference_store).load()
    ie, iz, ix, s = 1, 1, 1, 0  # eps 0.05, theta (30, 55) deg, Rbar 0.15
    eps, rbar = float(ds.eps[ie]), float(ds.rbar[ie, s])
    tz, tx = np.deg2rad(float(ds.theta_z_deg[iz])), np.deg2rad(float(ds.theta_x_deg[ix]))
    ref = mixing.intensity_curve(rbar, Protocol.symmetric(eps, tz, tx), periods=5, N=4, M=3)
    np.testing.assert_allclose(ds["I"].values[ie, iz, ix, s], ref.I, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(ds["left_out"].values[ie, iz, ix, s], ref.left_out)
    assert not np.allclose(ref.I[1:], 1.0)  # the cell really mixes (not a trivial curve)
    fit = mixing.fit_tau_bias(ref.I)
    np.testing.assert_allclose(ds["tau"].values[ie, iz, ix, s], fit.tau, rtol=1e-9)
    np.testing.assert_allclose(ds["bias"].values[ie, iz, ix, s], fit.bias, rtol=1e-9,
                               atol=1e-12)
    code = int(ds["fit_status"].values[ie, iz, ix, s])
    assert mixing.FIT_STATUSES[code] == fit.status


def test_resume_after_stop_and_torn_task(reference_store, params, client, tmp_path):
    path = tmp_path / "resume.zarr"
    # stop after 4 runs (2 tasks), on the cluster
    s1 = study.run_study(path, params, client=client, max_runs=4, progress=False)
    assert s1.runs_computed == 4 and not s1.complete
    g = store.create_or_open_store(path, params.to_dict())[0]
    done = store.done_mask(g)
    assert done.sum() == 2
    # a task killed between its data and its done flag: data written, not marked done
    ie, iz, ix = (int(v) for v in np.argwhere(~done)[0])
    g["I"][ie, iz, ix] = np.full((2, 6), 7.0)
    g["tau"][ie, iz, ix] = np.full(2, -1.0)
    # resume in process: skips the finished tasks, recomputes the torn one
    s2 = study.run_study(path, params, scheduler="none", progress=False)
    assert s2.runs_skipped == 4 and s2.runs_computed == 12 and s2.complete
    xr.testing.assert_identical(_science(path), _science(reference_store))
    s3 = study.run_study(path, params, scheduler="none", progress=False)
    assert s3.runs_computed == 0 and s3.complete


def test_mismatched_store_is_refused(reference_store, params, tmp_path):
    other = study.study_params(**{**TINY, "periods": 6})
    with pytest.raises(ValueError, match=r"other parameters \(periods: store 5 vs requested 6"):
        study.run_study(reference_store, other, scheduler="none", progress=False)
    other = study.study_params(**{**TINY, "eps": [0.15]})
    with pytest.raises(ValueError, match="other parameters.*eps"):
        study.run_study(reference_store, other, scheduler="none", progress=False)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "file.txt").write_text("x")
    with pytest.raises(ValueError, match="not a"):
        study.run_study(tmp_path / "junk", params, scheduler="none", progress=False)
    with pytest.raises(ValueError, match="does not exist"):
        study.run_study(tmp_path / "no" / "such.zarr", params, scheduler="none")
    with pytest.raises(ValueError, match="no study store"):
        study.load_study(tmp_path / "missing.zarr")


@pytest.mark.parametrize("kwargs, match", [
    (dict(eps=[1.2]), "eps"),
    (dict(eps=[]), "empty"),
    (dict(eps=[0.15, 0.15]), "repeated"),
    (dict(theta_z_deg=[-5.0]), ">= 0"),
    (dict(rbar=[0.1, 0.5]), r"rbar must lie in \(eps, 1\)"),
    (dict(n_shells=0), "shells"),
    (dict(periods=0), "periods"),
    (dict(N=2.5), "N must be"),
    (dict(method="rk4"), "unknown method"),
    (dict(method=object()), "must be a tumbler_ode Method"),
])
def test_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        study.study_params(**{**TINY, **kwargs})


def test_bad_run_arguments_and_grid(params, tmp_path):
    assert study.theta_grid() == study.PAPER_THETA_DEG and len(study.PAPER_THETA_DEG) == 15
    assert study.theta_grid(0, 90, 360) == (0.0, 90.0, 180.0, 270.0, 360.0)
    with pytest.raises(ValueError, match="step"):
        study.theta_grid(5, 0, 355)
    with pytest.raises(ValueError, match="start"):
        study.theta_grid(50, 5, 10)
    with pytest.raises(ValueError, match="scheduler"):
        study.run_study(tmp_path / "s.zarr", params, scheduler="bogus")
    with pytest.raises(ValueError, match="max_runs"):
        study.run_study(tmp_path / "s.zarr", params, scheduler="none", max_runs=-1)
    assert not (tmp_path / "s.zarr").exists()  # argument errors come before the store
    # the paper's default study
    p = study.study_params()
    assert p.n_runs == 4500 and p.n_tasks == 450
    assert p.n_runs * p.maps_per_run == pytest.approx(3.528e10, rel=1e-3)
    np.testing.assert_allclose((p.rbar[0][0], p.rbar[0][-1], p.rbar[1][0]), (0.25, 0.95, 0.15))


def test_cli_study_and_plot(reference_store, tmp_path, capsys):
    path = tmp_path / "cli.zarr"
    args = ["study", str(path), "--eps", "0.15,0.05", "--theta-z", "5,30", "--theta-x",
            "30,55", "--shells", "2", "--periods", "5", "--N", "4", "--M", "3",
            "--scheduler", "none", "--no-progress"]
    assert cli.main(args) == 0
    assert "16 runs computed" in capsys.readouterr().out
    xr.testing.assert_identical(_science(path), _science(reference_store))
    assert cli.main([*args[:-3], "--periods", "6", "--scheduler", "none"]) == 2
    assert "other parameters" in capsys.readouterr().err
    assert cli.main(["study", str(tmp_path / "x.zarr"), "--eps", "0.15,abc"]) == 2
    assert "comma-separated" in capsys.readouterr().err
    assert cli.main(["study", str(tmp_path / "x.zarr"), "--theta-step", "0"]) == 2
    assert cli.main(["study-plot", str(tmp_path / "none.zarr")]) == 2

    out = tmp_path / "report"
    assert cli.main(["study-plot", str(path), "--out", str(out)]) == 0
    for name in ("runs.csv", "scatter.png", "statistics.png", "findings.md"):
        assert (out / name).stat().st_size > 0
    import pandas as pd

    table = pd.read_csv(out / "runs.csv")
    ds = study.load_study(path).load()
    assert len(table) == 16
    row = table[(table.eps == 0.05) & (table.theta_z_deg == 30) & (table.theta_x_deg == 55)
                & (table.shell == 1)].iloc[0]
    np.testing.assert_allclose(row.tau, float(ds.tau.sel(eps=0.05, theta_z_deg=30, theta_x_deg=55)
                                              .isel(shell=1)), rtol=1e-9)
    text = (out / "findings.md").read_text()
    assert "| claim (paper) | measured | agrees |" in text and "PARTIAL" not in text


def test_partial_store_is_labelled(params, tmp_path):
    path = tmp_path / "part.zarr"
    study.run_study(path, params, scheduler="none", max_runs=6, progress=False)
    table = study_plots.study_table(path)
    assert len(table) == 6 and set(table.fit_status) <= set(mixing.FIT_STATUSES)
    assert "PARTIAL: 6 of 16 runs" in study_plots.findings(path)


def test_study_in_a_log_prints_progress_lines(params, tmp_path, monkeypatch, capsys):
    """stderr is not a terminal here: the study prints lines with runs done/total, the
    measured rate and the time left (every $TUMBLER_ODE_PROGRESS_S seconds)."""
    from tumbler_ode import progress

    monkeypatch.setenv(progress.ENV, "0.05")
    study.run_study(tmp_path / "p.zarr", params, scheduler="none", progress=True)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("study: ")]
    assert lines and "16/16 runs (100%)" in lines[-1] and "left" in lines[-1], err[-500:]


def test_study_table_lists_every_status_that_applies(reference_store):
    """`all_statuses=True` adds every status that applies; its first is the stored primary
    `fit_status` (the refit over the stored window is the stored fit)."""
    plain = study_plots.study_table(reference_store)
    table = study_plots.study_table(reference_store, all_statuses=True)
    assert "fit_statuses" not in plain and len(table) == len(plain) == 16
    firsts = table.fit_statuses.str.split("|").str[0]
    assert (firsts == table.fit_status).all()
    assert all(set(s.split("|")) <= set(mixing.FIT_STATUSES) for s in table.fit_statuses)
    refit = study_plots.study_table(reference_store, fit_periods=4)
    assert (refit.fit_statuses.str.split("|").str[0] == refit.fit_status).all()


@pytest.mark.slow
def test_kill9_loses_no_finished_run(reference_store, tmp_path):
    """A sweep killed with SIGKILL mid-run resumes to exactly the uninterrupted store."""
    path = tmp_path / "killed.zarr"
    cmd = [sys.executable, "-m", "tumbler_ode.cli", "study", str(path), "--eps", "0.15,0.05",
           "--theta-z", "5,30", "--theta-x", "30,55", "--shells", "2", "--periods", "5",
           "--N", "4", "--M", "3", "--scheduler", "none", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.time()
        while time.time() - t0 < 120:
            if path.exists():
                done = store.done_mask(store.create_or_open_store(
                    path, store.read_store_params(path))[0])
                if 1 <= done.sum() < done.size:
                    break
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    params = study.study_params(**TINY)
    s = study.run_study(path, params, scheduler="none", progress=False)
    assert s.complete and s.runs_skipped >= 2
    xr.testing.assert_identical(_science(path), _science(reference_store))


@pytest.mark.slow
@pytest.mark.parametrize("method, opts", [("diffrax", {"rtol": 1e-10, "atol": 1e-12}),
                                          ("scipy", {"rtol": 1e-10, "atol": 1e-12})])
def test_integrated_method_matches_exact(method, opts, tmp_path):
    """An integrated sweep gives the exact sweep's I(n) over a few periods (before chaos
    separates them): the same tracers fall into the same bins."""
    kw = dict(eps=[0.15], theta_z_deg=[30], theta_x_deg=[55], rbar=[0.5, 0.8], periods=3,
              N=2, M=3)
    ex = study.run_study(tmp_path / "ex.zarr", study.study_params(**kw), scheduler="none",
                         progress=False)
    m = method_from_name(method, **opts)
    it = study.run_study(tmp_path / "it.zarr", study.study_params(**kw, method=m),
                         scheduler="none", progress=False)
    assert ex.complete and it.complete
    a, b = study.load_study(tmp_path / "ex.zarr"), study.load_study(tmp_path / "it.zarr")
    np.testing.assert_allclose(b["I"].values, a["I"].values, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(b["left_out"].values, a["left_out"].values)
    assert study.study_params_of(tmp_path / "it.zarr").method == m


# --------------------------------------------------------------------------------------
# Local listeners, dry run, estimates, worker counts, lost workers
# --------------------------------------------------------------------------------------


def _listening(pids):
    psutil = pytest.importorskip("psutil")
    addrs = []
    for pid in pids:
        try:
            for con in psutil.Process(pid).net_connections(kind="inet"):
                if con.status == psutil.CONN_LISTEN:
                    addrs.append((pid, con.laddr.ip, con.laddr.port))
        except psutil.NoSuchProcess:
            pass
    return addrs


def test_local_cluster_listens_on_loopback_only(params, tmp_path):
    """Scheduler, nannies, workers and the dashboard of the default LocalCluster listen on
    127.0.0.1 only (checked on the sockets of the cluster's processes)."""
    psutil = pytest.importorskip("psutil")
    from dask.distributed import Client

    before = {p.pid for p in psutil.Process().children(recursive=True)}
    cluster = study_cluster.local_cluster(1, 1)
    try:
        c = Client(cluster)
        assert c.dashboard_link.startswith("http://127.0.0.1:")
        kids = {p.pid for p in psutil.Process().children(recursive=True)} - before
        addrs = _listening([os.getpid(), *kids])
        dash = int(c.dashboard_link.split(":")[2].split("/")[0])
        assert any(port == dash for _, _, port in addrs)  # the dashboard is among them
        assert len({pid for pid, _, _ in addrs}) >= 2  # scheduler (here) and the worker
        assert all(ip == "127.0.0.1" for _, ip, _ in addrs), addrs
        c.close()
    finally:
        cluster.close()
    lines = []
    s = study.run_study(tmp_path / "l.zarr", params, n_workers=1, progress=False,
                        log=lines.append)
    assert s.workers == 1 and not s.in_process
    assert any(ln.startswith("dask dashboard: http://127.0.0.1:") for ln in lines)


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs CPU affinity and 2 cores")
def test_local_workers_pinned_to_their_cores_without_dask_trim_setting():
    """The LocalCluster's workers run on disjoint cores once warmed (XLA sizes its thread
    pool by the affinity), and their environment has no MALLOC_TRIM_THRESHOLD_ (dask's
    nannies set it; it turns off glibc's dynamic mmap threshold)."""
    from dask.distributed import Client

    cluster = study_cluster.local_cluster(2, 1, dashboard_address=None)
    try:
        pin = cluster.tumbler_ode_worker_cores
        assert sorted(pin) == [0, 1] and not (pin[0] & pin[1])
        assert all(len(c) == 1 for c in pin.values())
        c = Client(cluster)
        assert set(c.run(os.getenv, "MALLOC_TRIM_THRESHOLD_").values()) == {None}
        c.run(run.warm_worker, 1, 2, 2, 2, None, pin)  # tiny shapes: a quick compile
        names = {a: w["name"] for a, w in c.scheduler_info(n_workers=-1)["workers"].items()}
        aff = c.run(os.sched_getaffinity, 0)
        assert {names[a]: set(v) for a, v in aff.items()} == pin
        c.close()
    finally:
        cluster.close()
    assert study_cluster.worker_cores(3, 1) is None or len(os.sched_getaffinity(0)) >= 3
    assert study_cluster.worker_cores(1, 64) is None  # more cores than there are: no pinning


def test_dry_run_estimate_and_in_process_count(params, tmp_path, capsys):
    path = tmp_path / "dry.zarr"
    args = ["study", str(path), "--eps", "0.15,0.05", "--theta-z", "5,30", "--theta-x",
            "30,55", "--shells", "2", "--periods", "5", "--N", "4", "--M", "3", "--dry-run"]
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert "new store" in out and "16 in 8 tasks; 0 done, 16 to run" in out
    assert "estimate: 2.3e+04 maps" in out and not path.exists()
    s = study.run_study(path, params, scheduler="none", progress=False, max_runs=4)
    assert s.in_process and s.workers == 1 and s.workers_used == 1
    assert "in process (1 worker: this process)" in s.text() and "0 worker" not in s.text()
    assert cli.main(args) == 0
    assert "existing store (resumed)" in capsys.readouterr().out
    assert cli.main([*args[:-1], "--periods", "6", "--dry-run"]) == 2  # other parameters
    assert "other parameters" in capsys.readouterr().err


def test_lost_worker_is_reported_and_the_store_is_identical(tmp_path):
    """A worker killed (SIGKILL) while it runs a task: its tasks are rescheduled, the loss
    is reported (warn), and the store equals the in-process one bit for bit."""
    from dask.distributed import Client

    kw = dict(eps=[0.15, 0.05], theta_z_deg=[5, 30], theta_x_deg=[30, 55], n_shells=2,
              periods=100, N=14, M=6)
    p = study.study_params(**kw)
    ref = study.run_study(tmp_path / "ref.zarr", p, scheduler="none", progress=False)
    assert ref.complete
    cluster = study_cluster.local_cluster(2, 1)
    c = Client(cluster)
    warned = []
    try:
        pids = c.run(os.getpid)
        victim = sorted(pids.values())[0]
        killed = []

        def log(line):
            if "warmed" in line and not killed:
                import threading

                def kill():
                    while not c.processing().get(next(w for w, pid in pids.items()
                                                      if pid == victim)):
                        time.sleep(0.01)
                    os.kill(victim, signal.SIGKILL)
                    killed.append(victim)

                threading.Thread(target=kill, daemon=True).start()

        s = study.run_study(tmp_path / "lost.zarr", p, client=c, progress=False, log=log,
                            warn=warned.append)
    finally:
        c.close()
        cluster.close()
    assert killed and s.complete and s.lost_workers == 1
    assert len(warned) == 1 and warned[0].startswith("lost worker tcp://127.0.0.1:")
    assert re.search(r": [1-9]\d* task\(s\) rescheduled on the other workers: \(eps ", warned[0])
    xr.testing.assert_identical(_science(tmp_path / "lost.zarr"), _science(tmp_path / "ref.zarr"))


def test_stale_creating_folder_of_a_dead_process_is_removed(tmp_path, capsys):
    """A store creation killed half-way leaves `.NAME.creating-PID`; the next creation
    removes it (its process is gone) and says so; a live process's folder stays."""
    import os
    import subprocess
    import sys

    from tumbler_ode.study import store

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    pid = int(dead.stdout)
    stale = tmp_path / f".s.zarr.creating-{pid}"
    stale.mkdir()
    live = tmp_path / f".s.zarr.creating-{os.getppid()}"
    live.mkdir()
    store._remove_stale_creating(tmp_path / "s.zarr")
    assert not stale.exists() and live.exists()
    assert "removed" in capsys.readouterr().err
