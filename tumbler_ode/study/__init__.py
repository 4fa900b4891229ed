"""The parametric study: `run` (tasks on Dask into a resumable zarr store), `store` (the store
and its xarray view), `plots` (figures, per-run table, findings).

`run_study` and `load_study` are re-exported here.
"""

from tumbler_ode.study.run import load_study, run_study  # noqa: E402,F401

__all__ = ["load_study", "run_study"]
