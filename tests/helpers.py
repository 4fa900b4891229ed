"""Shared test helpers: random points in the tumbler, hard cases, and tolerances.

Tolerances are stated once here, scaled to what each method promises.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Exact map against its own ODE / group property / periodicity (round-off level).
EXACT_RTOL = 1e-10
#: Exact map against an independent adaptive integration at rtol 1e-12.
EXACT_VS_SCIPY_ATOL = 1e-9
#: Group property and orbit periodicity of the exact map.
GROUP_ATOL = 1e-12

EPS_VALUES = (0.5, 0.15, 0.05, 0.01)

#: The constant of the integrators' stated error bound (README, docs/MODEL.md, "Integrators
#: at the hard places"; `tumbler_ode.integrators.result.error_bound`).
SILENT_FACTOR = 30.0


def silent_bound(rtol, atol, theta, eps):
    """The stated bound of a successful integrated rotation, written out here once more so
    that the tests check the library's formula:
    `30 sqrt(max(rtol, atol)) (1 + theta/pi) / sqrt(1 - eps^2)`."""
    return SILENT_FACTOR * np.sqrt(max(rtol, atol)) * (1.0 + theta / np.pi) / np.sqrt(
        1.0 - eps * eps)


def random_points(n: int, seed: int = 0) -> np.ndarray:
    """`n` points uniform in volume in the half ball (`tumbler_ode.core.model.random_points`)."""
    from tumbler_ode.core import model

    return model.random_points(n, seed)


def region_points(n: int, axis: str, eps: float, layer: bool, seed: int = 0) -> np.ndarray:
    """`n` random points that lie in the flowing layer (`layer=True`) or in the bulk of
    the rotation about `axis`."""
    from tumbler_ode.core import model

    rng = np.random.default_rng(seed)
    out = []
    while sum(len(o) for o in out) < n:
        p = random_points(4 * n, int(rng.integers(1 << 30)))
        if layer:  # squeeze y into the layer: y = -t*delta, 0 <= t < 1
            d = np.asarray(model.delta(p, axis, eps))
            p[:, 1] = -rng.uniform(0.0, 0.999, len(p)) * d
        m = np.asarray(model.in_layer(p, axis, eps)) == layer
        out.append(p[m])
    return np.concatenate(out)[:n]


#: A tiny parametric study (2 eps, 2 x 2 angles, 2 shells, 5 periods, N = 4, M = 3): the
#: store and study tests share it.
TINY_STUDY = dict(eps=[0.15, 0.05], theta_z_deg=[5, 30], theta_x_deg=[30, 55], n_shells=2,
                  periods=5, N=4, M=3)


def tiny_study_store(path, params=None):
    """The tiny study (`TINY_STUDY`, or `params`) run to completion in this process into the
    store `path`. **Returns:** its `StudySummary`."""
    # here, not at the top: the study needs zarr and dask, which the callers skip without
    from tumbler_ode import study

    params = study.study_params(**TINY_STUDY) if params is None else params
    return study.run_study(path, params, scheduler="none", progress=False)


def file_tree(d: Path) -> set[str]:
    """Every path below the folder `d`, relative to it (a refused command leaves it as it
    was)."""
    return {str(p.relative_to(d)) for p in Path(d).rglob("*")}
