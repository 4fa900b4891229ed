"""Study parameters (`tumbler_ode.study.parameters`): the store's record of a study, the
method as a `Method` built from the registry, and stores written before it."""

from __future__ import annotations

import pytest
from helpers import TINY_STUDY

pytest.importorskip("zarr")
pytest.importorskip("xarray")

from tumbler_ode import study  # noqa: E402
from tumbler_ode.methods import Diffrax, Exact, Scipy  # noqa: E402
from tumbler_ode.study import store  # noqa: E402
from tumbler_ode.study.parameters import params_from_dict  # noqa: E402


def test_grid_record_is_the_stored_format():
    """A grid study records exactly the dictionary stores have always held (its hash, the
    store's identity, does not change)."""
    p = study.study_params(**TINY_STUDY)
    assert p.to_dict() == {
        "eps": [0.15, 0.05], "theta_z_deg": [5.0, 30.0], "theta_x_deg": [30.0, 55.0],
        "rbar": [[0.25, 0.95], [0.15, 0.95]], "periods": 5, "N": 4, "M": 3,
        "method": "exact", "solver_opts": {}}
    assert p.method == Exact() and params_from_dict(p.to_dict()) == p
    q = study.study_params(**TINY_STUDY, method=Diffrax(rtol=1e-8, solver="dopri8"))
    assert q.to_dict()["method"] == "diffrax"
    assert q.to_dict()["solver_opts"] == {"solver": "dopri8", "rtol": 1e-8}
    assert params_from_dict(q.to_dict()).method == Diffrax(rtol=1e-8, solver="dopri8")
    assert study.study_params(**TINY_STUDY, method="scipy").method == Scipy()


def test_a_store_with_default_options_written_out_resumes(tmp_path):
    """Stores written before record the options they were given, defaults included
    (`{"rtol": 1e-10}`); they map through the registry to the same Method and resume."""
    p = study.study_params(**TINY_STUDY, method=Diffrax())
    old = {**p.to_dict(), "solver_opts": {"rtol": 1e-10, "atol": 1e-12}}
    store.create_or_open_store(tmp_path / "old.zarr", old)
    assert study.study_params_of(tmp_path / "old.zarr") == p
    s = study.run_study(tmp_path / "old.zarr", p, scheduler="none", max_runs=0,
                        progress=False)
    assert s.runs_computed == 0 and not s.complete
    assert store.read_store_params(tmp_path / "old.zarr") == old  # left as it was
    other = study.study_params(**TINY_STUDY, method=Diffrax(rtol=1e-8))
    with pytest.raises(ValueError, match=r"other parameters \(solver_opts: store"):
        study.run_study(tmp_path / "old.zarr", other, scheduler="none", max_runs=0)


def test_method_must_be_recordable():
    with pytest.raises(ValueError, match="unknown method 'rk4'"):
        study.study_params(**TINY_STUDY, method="rk4")
    with pytest.raises(ValueError, match="must be a tumbler_ode Method"):
        study.study_params(**TINY_STUDY, method=3)
