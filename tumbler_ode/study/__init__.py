"""The parametric study: `parameters` (grid or list of protocols, shells, `Method`),
`estimate` (cost and dry run), `cluster` (the Dask cluster), `memory` (peak RSS), `run`
(tasks on Dask into a resumable zarr store), `protocols` (protocol lists from text, TOML
and CSV), `store` (the store and its xarray view), `plots` (figures, per-run table,
findings).

The names a study needs are here: `study_params`, `run_study`, `plan_study`,
`load_study`, `study_params_of`, `theta_grid`, `diagonal`, `read_protocols`.
"""

from tumbler_ode.study.estimate import estimate_study, plan_study
from tumbler_ode.study.parameters import (
    PAPER_EPS,
    PAPER_SHELLS,
    PAPER_THETA_DEG,
    StudyParams,
    paper_rbar,
    study_params,
    study_params_of,
    theta_grid,
)
from tumbler_ode.study.protocols import diagonal, line, parse_protocols, read_protocols
from tumbler_ode.study.run import StudySummary, load_study, run_study, task_curves

__all__ = [
    "PAPER_EPS",
    "PAPER_SHELLS",
    "PAPER_THETA_DEG",
    "StudyParams",
    "StudySummary",
    "diagonal",
    "estimate_study",
    "line",
    "load_study",
    "paper_rbar",
    "parse_protocols",
    "plan_study",
    "read_protocols",
    "run_study",
    "study_params",
    "study_params_of",
    "task_curves",
    "theta_grid",
]
