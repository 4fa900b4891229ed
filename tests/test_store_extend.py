"""Extending a study store with new eps, angles or shells (append along the grid) without
recomputing the finished runs (`store.extend_store`, `study.run_study(..., extend=True)`)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("xarray")
pytest.importorskip("zarr")

from tumbler_ode import study  # noqa: E402
from tumbler_ode.study import run, store  # noqa: E402

BASE = dict(periods=5, N=4, M=3)
SMALL = dict(eps=[0.15], theta_z_deg=[5, 30], theta_x_deg=[30], rbar=[0.4, 0.6], **BASE)
BIG = dict(eps=[0.15, 0.05], theta_z_deg=[5, 30, 55], theta_x_deg=[30], rbar=[0.4, 0.6, 0.8],
           **BASE)


@pytest.fixture
def counted(monkeypatch):
    """Count the (task, shell) runs actually computed by `study.task_curves`."""
    calls = []
    real = run.task_curves

    def spy(rbar, protocol, *a, **k):
        calls.extend((float(protocol.eps), round(float(protocol.theta_z_deg), 9),
                      round(float(protocol.theta_x_deg), 9), float(r)) for r in rbar)
        return real(rbar, protocol, *a, **k)

    monkeypatch.setattr(run, "task_curves", spy)
    return calls


def _run(path, **kw):
    return study.run_study(path, study.study_params(**kw.pop("p")), scheduler="none",
                           progress=False, **kw)


def test_extend_adds_eps_angles_and_shells_without_recomputing(tmp_path, counted):
    path = tmp_path / "s.zarr"
    _run(path, p=SMALL)
    small = study.load_study(path).load()
    n_small = len(counted)
    assert n_small == 4
    with pytest.raises(ValueError, match="extend=True"):
        _run(path, p=BIG)
    counted.clear()
    summary = _run(path, p=BIG, extend=True)
    big_p = study.study_params(**BIG)
    assert summary.runs_skipped == 4 and summary.runs_computed == big_p.n_runs - 4 == len(counted)
    # not one finished run was computed again
    old = {(0.15, tz, 30.0, r) for tz in (5.0, 30.0) for r in (0.4, 0.6)}
    assert not old & set(counted)
    ds = study.load_study(path).load()
    assert ds["done"].values.all() and store.is_consolidated(path)
    assert store.read_store_params(path) == big_p.to_dict()
    # the old runs are copied bit for bit
    for name in ("I", "left_out", "tau", "bias", "r2", "rmse", "fit_status"):
        a = small[name].sel(eps=0.15, theta_z_deg=[5, 30], theta_x_deg=[30]).values
        b = ds[name].sel(eps=0.15, theta_z_deg=[5, 30], theta_x_deg=[30]).isel(shell=[0, 1]).values
        np.testing.assert_array_equal(a, b)
    # and the extended store equals one computed from scratch
    fresh = tmp_path / "fresh.zarr"
    _run(fresh, p=BIG)
    f = study.load_study(fresh).load()
    np.testing.assert_allclose(ds["I"].values, f["I"].values, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(ds["left_out"].values, f["left_out"].values)
    np.testing.assert_array_equal(ds["fit_status"].values, f["fit_status"].values)
    # a second run is a plain resume: nothing to do
    counted.clear()
    again = _run(path, p=BIG, extend=True)
    assert again.runs_computed == 0 and not counted


def test_extend_of_a_partial_store_keeps_its_finished_runs(tmp_path, counted):
    path = tmp_path / "p.zarr"
    _run(path, p=SMALL, max_runs=2)  # one task of two shells
    assert len(counted) == 2
    counted.clear()
    summary = _run(path, p=BIG, extend=True)
    assert summary.runs_skipped == 2 and len(counted) == study.study_params(**BIG).n_runs - 2


@pytest.mark.parametrize("change, match", [
    (dict(periods=6), "periods"),
    (dict(M=4), "M"),
    (dict(theta_z_deg=[30, 55]), "theta_z_deg 5"),
    (dict(rbar=[0.4, 0.8]), r"rbar \(eps 0.15\) 0.6"),
    (dict(eps=[0.05]), "eps 0.15"),
])
def test_extend_refuses_to_drop_runs_or_change_fixed_parameters(tmp_path, change, match):
    path = tmp_path / "r.zarr"
    _run(path, p=SMALL)
    before = store.read_store_params(path)
    with pytest.raises(ValueError, match=match):
        _run(path, p={**SMALL, **change}, extend=True)
    assert store.read_store_params(path) == before  # untouched
    assert not list(tmp_path.glob(".r.zarr.*"))


def _as_format_1(src, dst):
    """A copy of the store `src` in the layout of format 1 (angle dims `theta_z`, `theta_x`
    in degrees), as earlier versions wrote it."""
    import xarray as xr

    ds = xr.open_zarr(str(src), consolidated=False).load()
    ds = ds.rename({"theta_z_deg": "theta_z", "theta_x_deg": "theta_x"})
    ds.attrs["store_format"] = 1
    enc = {k: {"chunks": tuple(1 if d in ("eps", "theta_z", "theta_x") else n
                               for d, n in zip(v.dims, v.shape, strict=True))}
           for k, v in ds.data_vars.items()}
    for k in ("left_out", "fit_status", "done"):
        enc[k]["_FillValue"] = None
    ds.to_zarr(str(dst), mode="w-", encoding=enc, zarr_format=3, consolidated=False)


def test_one_name_per_quantity_and_format_1_stores_still_read(tmp_path, counted):
    import pandas as pd

    from tumbler_ode.study import plots as study_plots

    new = tmp_path / "new.zarr"
    _run(new, p=SMALL)
    ds = study.load_study(new)
    # degrees are theta_*_deg in the store, the parameters, the CSV and select()
    assert {"theta_z_deg", "theta_x_deg"} <= set(ds.dims) and "theta_z" not in ds.dims
    assert ds["theta_z_deg"].attrs["units"] == "degree"
    assert set(study.study_params(**SMALL).to_dict()) >= {"theta_z_deg", "theta_x_deg"}
    table = study_plots.study_table(new)
    assert {"theta_z_deg", "theta_x_deg"} <= set(table.columns)
    one = store.select(ds, eps=0.15, theta_z_deg=30, theta_x_deg=30, rbar=0.6)
    with pytest.warns(DeprecationWarning, match="theta_z_deg"):
        old_kw = store.select(ds, eps=0.15, theta_z=30, theta_x=30, rbar=0.6)
    assert float(old_kw["tau"]) == float(one["tau"])
    with pytest.raises(TypeError):
        store.select(ds, theta_y=3)
    # a store written by an earlier version (format 1) opens with the new names ...
    old = tmp_path / "old.zarr"
    _as_format_1(new, old)
    assert store.read_store_params(old) == store.read_store_params(new)
    o = study.load_study(old)
    assert {"theta_z_deg", "theta_x_deg"} <= set(o.dims)
    assert float(store.select(old, eps=0.15, theta_z_deg=30, theta_x_deg=30,
                              rbar=0.6)["tau"]) == float(one["tau"])
    pd.testing.assert_frame_equal(study_plots.study_table(old), table)
    # ... resumes with nothing to do, and extends (to format 2)
    counted.clear()
    assert _run(old, p=SMALL).runs_computed == 0 and not counted
    s = _run(old, p=BIG, extend=True)
    assert s.runs_skipped == 4 and s.complete
    ext = study.load_study(old)
    assert ext.attrs["store_format"] == store.STORE_FORMAT
    np.testing.assert_array_equal(
        ext["I"].sel(eps=0.15, theta_z_deg=[5, 30]).isel(shell=[0, 1]).values,
        ds["I"].values[0])


def test_cli_study_extend(tmp_path):
    """`tumbler-ode study STORE --extend` adds a shell to a finished store; without the
    flag the larger grid is refused with a one-line message naming --extend."""
    from tumbler_ode import cli

    store = str(tmp_path / "s.zarr")
    base = ["study", store, "--eps", "0.15", "--theta-z", "45", "--theta-x", "65",
            "--periods", "3", "--N", "2", "--M", "1", "--scheduler", "none", "--no-progress"]
    assert cli.main(base + ["--rbar", "0.5"]) == 0
    assert cli.main(base + ["--rbar", "0.5,0.7"]) == 2
    assert cli.main(base + ["--rbar", "0.5,0.7", "--extend"]) == 0
    from tumbler_ode.study import store as S

    ds = S.open_dataset(store)
    assert ds.sizes["shell"] == 2 and (ds["fit_status"].values >= 0).all()
