"""A real cluster: a `dask scheduler` and two `dask worker` processes started from the
command line (as on a cluster's nodes, here on 127.0.0.1 at a random free port), and
`tumbler-ode study --scheduler tcp://127.0.0.1:PORT` on the tiny study. The store must be
the default LocalCluster's bit for bit (every data variable and coordinate, the
parameters; only the creation time stamp differs).

The recipe this follows is docs/STUDY.md's "Running on a real cluster".
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import TINY_STUDY

xr = pytest.importorskip("xarray")
pytest.importorskip("zarr")
pytest.importorskip("dask.distributed")

pytestmark = pytest.mark.slow  # about 40-90 s on 2 cores: three processes and two CLI runs


def _cli() -> list[str]:
    """The `tumbler-ode` console script of this environment (or the same entry point)."""
    exe = shutil.which("tumbler-ode", path=str(Path(sys.executable).parent))
    if exe:
        return [exe]
    return [sys.executable, "-c", "import sys; from tumbler_ode import cli; "
            "raise SystemExit(cli.main(sys.argv[1:]))"]


def _study_args(store: Path) -> list[str]:
    t = TINY_STUDY
    return ["study", str(store), "--eps", ",".join(str(e) for e in t["eps"]),
            "--theta-z", ",".join(str(a) for a in t["theta_z_deg"]),
            "--theta-x", ",".join(str(a) for a in t["theta_x_deg"]),
            "--shells", str(t["n_shells"]), "--periods", str(t["periods"]),
            "--N", str(t["N"]), "--M", str(t["M"]), "--no-progress"]


def _start(args, log: Path) -> subprocess.Popen:
    # own session: the process and anything it spawns can be ended by its group id
    return subprocess.Popen(args, stdout=log.open("w"), stderr=subprocess.STDOUT,
                            start_new_session=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))


def _stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + 20
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10)


def _wait_for_workers(address: str, n: int, timeout: float = 120.0) -> None:
    from dask.distributed import Client

    with Client(address, timeout=timeout) as c:
        c.wait_for_workers(n, timeout=timeout)


def _assert_bitwise_identical(a, b) -> None:
    assert set(a.data_vars) == set(b.data_vars)
    assert set(a.coords) == set(b.coords)
    for name in [*a.data_vars, *a.coords]:
        x, y = a[name], b[name]
        assert x.dims == y.dims and x.dtype == y.dtype, name
        xv, yv = np.asarray(x.values), np.asarray(y.values)
        if xv.dtype.kind in "fciub":  # the bits, NaNs included
            assert xv.shape == yv.shape and xv.tobytes() == yv.tobytes(), name
        else:
            np.testing.assert_array_equal(xv, yv, err_msg=name)
    attrs_a = {k: v for k, v in a.attrs.items() if k != "created_utc"}
    attrs_b = {k: v for k, v in b.attrs.items() if k != "created_utc"}
    assert attrs_a == attrs_b


def test_cli_study_on_a_scheduler_and_two_workers_equals_local_cluster(tmp_path):
    dask = [sys.executable, "-m", "dask"]
    sched_file = tmp_path / "scheduler.json"
    procs = []
    try:
        # port 0: the scheduler takes a free port and writes its address to the file
        procs.append(_start([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                             "--no-dashboard", "--scheduler-file", str(sched_file)],
                            tmp_path / "scheduler.log"))
        deadline = time.monotonic() + 120
        while not (sched_file.exists() and sched_file.stat().st_size > 0):
            assert procs[0].poll() is None, (tmp_path / "scheduler.log").read_text()
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for i in range(2):
            procs.append(_start([*dask, "worker", address, "--host", "127.0.0.1",
                                 "--nthreads", "1", "--no-nanny", "--no-dashboard",
                                 "--memory-limit", "1.5GiB", "--name", f"w{i}"],
                                tmp_path / f"worker{i}.log"))
        _wait_for_workers(address, 2)

        out = subprocess.run([*_cli(), *_study_args(tmp_path / "cluster.zarr"),
                              "--scheduler", address], capture_output=True, text=True,
                             timeout=600)
        assert out.returncode == 0, out.stdout + out.stderr
        assert "16 runs computed" in out.stdout, out.stdout
        # the cluster is left running: both workers are still there
        _wait_for_workers(address, 2, timeout=10)
    finally:
        _stop(procs[::-1])
    # the default: a LocalCluster on 127.0.0.1 sized to the machine
    ref = subprocess.run([*_cli(), *_study_args(tmp_path / "local.zarr")], capture_output=True,
                         text=True, timeout=600)
    assert ref.returncode == 0, ref.stdout + ref.stderr

    a = xr.open_zarr(str(tmp_path / "cluster.zarr"), consolidated=False).load()
    b = xr.open_zarr(str(tmp_path / "local.zarr"), consolidated=False).load()
    assert bool(a["done"].all()) and bool(b["done"].all())
    _assert_bitwise_identical(a, b)
