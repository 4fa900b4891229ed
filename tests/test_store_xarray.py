"""The study store for xarray users: consolidated metadata once complete, decoded fit
statuses, selection by parameter value (`store.select`)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from helpers import TINY_STUDY, tiny_study_store

xr = pytest.importorskip("xarray")
pytest.importorskip("zarr")

from tumbler_ode.analysis import mixing  # noqa: E402
from tumbler_ode.study import plots as study_plots  # noqa: E402
from tumbler_ode.study import run as study  # noqa: E402
from tumbler_ode.study import store  # noqa: E402

TINY = TINY_STUDY


@pytest.fixture(scope="module")
def params():
    return study.study_params(**TINY)


@pytest.fixture(scope="module")
def complete(tmp_path_factory, params):
    path = tmp_path_factory.mktemp("xr") / "done.zarr"
    tiny_study_store(path, params)
    return path


def test_complete_store_is_consolidated_and_opens_without_warning(complete):
    assert store.is_consolidated(complete)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = xr.open_zarr(str(complete))
    assert set(ds.data_vars) >= {"I", "tau", "bias", "fit_status", "done"}
    store.consolidate(complete)  # idempotent
    assert store.is_consolidated(complete)


def test_partial_store_is_not_consolidated_until_complete(tmp_path, params):
    path = tmp_path / "part.zarr"
    study.run_study(path, params, scheduler="none", progress=False, max_runs=4)
    assert not store.is_consolidated(path)
    names = study.load_study(path)["fit_status_name"].values
    assert (names == "missing").sum() == params.n_runs - 4
    study.run_study(path, params, scheduler="none", progress=False)  # resume to the end
    assert store.is_consolidated(path)


def test_fit_status_is_decoded_with_cf_flags(complete):
    ds = study.load_study(complete)
    fs = ds["fit_status"]
    assert fs.dtype == np.int8
    assert fs.attrs["flag_values"] == list(range(-1, len(mixing.FIT_STATUSES)))
    assert fs.attrs["flag_meanings"].split() == ["missing", *mixing.FIT_STATUSES]
    names = ds["fit_status_name"].values
    codes = fs.values
    assert names.shape == codes.shape
    assert all(n == store.status_names()[c + 1] for n, c in zip(names.ravel(), codes.ravel(),
                                                                strict=True))
    # the same names as the per-run table
    table = study_plots.study_table(complete)
    row = table.iloc[0]
    sel = store.select(ds, eps=row.eps, theta_z_deg=row.theta_z_deg, theta_x_deg=row.theta_x_deg,
                       rbar=row.rbar)
    assert str(sel["fit_status_name"].values) == row.fit_status


def test_select_by_value(complete, params):
    ds = study.load_study(complete)
    one = store.select(ds, eps=0.05, theta_z_deg=30, theta_x_deg=55)
    assert one["tau"].dims == ("rbar",)
    np.testing.assert_allclose(one["rbar"].values, params.rbar[1])
    r = params.rbar[1][1]
    run = store.select(complete, eps=0.05, theta_z_deg=30.0, theta_x_deg=55.0, rbar=r)
    assert run["tau"].ndim == 0
    assert float(run["tau"]) == float(ds["tau"].values[1, 1, 1, 1])
    # with one eps, rbar is an index: .sel works afterwards
    assert float(store.select(ds, eps=0.05).sel(rbar=r, theta_z_deg=30, theta_x_deg=55)["tau"]) == \
        float(run["tau"])
    # lists keep the dimension
    two = store.select(ds, eps=0.15, theta_z_deg=[5, 30])
    assert two.sizes["theta_z_deg"] == 2 and "rbar" in two.dims


def test_select_errors_and_nearest(complete):
    ds = study.load_study(complete)
    with pytest.raises(ValueError, match="theta_z_deg = 45 is not in the store"):
        store.select(ds, eps=0.15, theta_z_deg=45)
    assert float(store.select(ds, eps=0.15, theta_z_deg=45, nearest=True)["theta_z_deg"]) == 30.0
    with pytest.raises(ValueError, match="rbar selects shells of one eps"):
        store.select(ds, rbar=0.95)
