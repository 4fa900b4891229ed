"""The parameters of a study: its grid or list of protocols, shells, counts and `Method`.

A study is a set of runs `(eps, theta_z, theta_x, Rbar)`. Its protocols are either the full
grid `eps x theta_z x theta_x` or a list of protocols (`protocols_deg`: the diagonal, a
line, scattered points); either way the store's layout is the grid of the values that
occur (`StudyParams.shape`) and a list study computes only its listed cells
(`StudyParams.tasks`). Angles are in degrees here, at the user's edge (`_deg` names); the
runs are made from `Protocol.symmetric_deg`, so a listed protocol and the same grid cell
give the same numbers.

The method is a `Method` object; the store records its registry name (`METHODS`) and the
options that differ from the method's defaults, and a store is read back through the
registry (`params_from_dict`).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence

import numpy as np

from tumbler_ode.core import model
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.methods import METHODS, Exact, Method, as_method, method_from_name
from tumbler_ode.study import store as _store

__all__ = [
    "PAPER_EPS",
    "PAPER_THETA_DEG",
    "PAPER_SHELLS",
    "CONVENTIONS",
    "theta_grid",
    "paper_rbar",
    "StudyParams",
    "study_params",
    "params_from_dict",
    "study_params_of",
    "stored_params_dict",
]

PAPER_EPS = (0.15, 0.05)
PAPER_THETA_DEG = tuple(float(t) for t in range(5, 356, 25))
PAPER_SHELLS = 10
CONVENTIONS = ("docs/MODEL.md: N x N equal-area bins of the bulk zone (phi = atan2(x, z), "
               "equal heights in y), M x M tracers per bin, gray where x >= 0, layer tracers "
               "left out at sampling, empty bins skipped; fit (I(0) - bias) exp(-n/tau) + bias "
               "over n = 0..p; angles in degrees; symmetric eps_z = eps_x = eps")


def theta_grid(start: float = 5.0, step: float = 25.0, stop: float = 355.0) -> tuple:
    """Angles `start, start + step, ..., <= stop` in degrees (`stop` included when on the grid).

    **Raises:** `ValueError` unless `step > 0` and `0 <= start <= stop`.
    """
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"angle step must be > 0, got {step!r}")
    if not (np.isfinite(start) and np.isfinite(stop) and 0 <= start <= stop):
        raise ValueError(f"need 0 <= angle start <= angle stop, got {start!r}, {stop!r}")
    n = int(np.floor((stop - start) / step + 1e-9)) + 1
    return tuple(float(round(start + i * step, 12)) for i in range(n))


def paper_rbar(eps: float, n_shells: int = PAPER_SHELLS) -> tuple:
    """The paper's shells: `n_shells` equispaced `Rbar` from `eps + 0.1` to `0.95`."""
    if n_shells == 1:
        return (round(float(eps) + 0.1, 12),)
    return tuple(float(round(r, 12)) for r in np.linspace(eps + 0.1, 0.95, n_shells))


def _method_options(method: Method) -> dict:
    """The options of `method` that differ from its defaults (what the store records)."""
    defaults = {f.name: f.default for f in dataclasses.fields(method)}
    return {k: v for k, v in method.options().items() if v != defaults.get(k)}


@dataclasses.dataclass(frozen=True)
class StudyParams:
    """The parameters of a study (validated by `study_params`; JSON in the store).

    - `eps`: layer depths; `theta_z_deg`, `theta_x_deg`: the angle axes in degrees (the
      grid, or the values that occur in `protocols_deg`);
    - `rbar`: the shells per `eps` (one tuple of equal length per `eps`);
    - `periods`, `N`, `M`: periods `p`, bins and tracers per direction;
    - `method`: the `Method` of every run (registry `METHODS`);
    - `protocols_deg`: `None` for the full grid, else the listed protocols as
      `(eps, theta_z_deg, theta_x_deg)` triples (each on the axes above).
    """

    eps: tuple
    theta_z_deg: tuple
    theta_x_deg: tuple
    rbar: tuple
    periods: int = 200
    N: int = 14
    M: int = 10
    method: Method = dataclasses.field(default_factory=Exact)
    protocols_deg: tuple | None = None

    def to_dict(self) -> dict:
        """JSON-serialisable dictionary (what the store records and compares): the method as
        its registry name and the options that differ from its defaults; `protocols` only
        for a list study (a grid study's dictionary has no such key)."""
        d = {"eps": list(self.eps), "theta_z_deg": list(self.theta_z_deg),
             "theta_x_deg": list(self.theta_x_deg), "rbar": [list(r) for r in self.rbar],
             "periods": self.periods, "N": self.N, "M": self.M, "method": self.method.name,
             "solver_opts": _method_options(self.method)}
        if self.protocols_deg is not None:
            d["protocols"] = [list(p) for p in self.protocols_deg]
        return d

    @property
    def shape(self) -> tuple:
        """`(eps, theta_z, theta_x, shell)` sizes of the store's arrays."""
        return (len(self.eps), len(self.theta_z_deg), len(self.theta_x_deg), len(self.rbar[0]))

    @property
    def is_list(self) -> bool:
        """Whether the study is a list of protocols (not the full grid)."""
        return self.protocols_deg is not None

    def tasks(self) -> list[tuple[int, int, int]]:
        """The study's tasks as grid indices `(i_eps, i_theta_z, i_theta_x)`, in C order:
        every cell of the grid, or the listed cells."""
        return [tuple(int(v) for v in ix)  # type: ignore[misc]
                for ix in np.argwhere(_store.wanted_mask(self.to_dict()))]

    @property
    def n_tasks(self) -> int:
        return int(np.prod(self.shape[:3])) if self.protocols_deg is None \
            else len(self.protocols_deg)

    @property
    def n_runs(self) -> int:
        return self.n_tasks * self.shape[3]

    def protocol(self, ie: int, iz: int, ix: int) -> Protocol:
        """The `Protocol` of grid cell `(eps[ie], theta_z_deg[iz], theta_x_deg[ix])`
        (degrees converted once, by `Protocol.symmetric_deg`)."""
        return Protocol.symmetric_deg(self.eps[ie], self.theta_z_deg[iz],
                                      self.theta_x_deg[ix])

    @property
    def maps_per_run(self) -> int:
        """Single-rotation maps of one run: tracers x periods x 2 rotations."""
        return self.N**2 * self.M**2 * self.periods * 2


def _floats(seq, name: str, distinct: bool = True) -> tuple:
    try:
        vals = tuple(float(v) for v in np.atleast_1d(np.asarray(seq, dtype=np.float64)))
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a list of numbers, got {seq!r}") from None
    if not vals:
        raise ValueError(f"{name} must not be empty")
    if distinct and len(set(vals)) != len(vals):
        raise ValueError(f"{name} has repeated values: {list(vals)}")
    return vals


def _unique(vals) -> tuple:
    """The distinct values in order of first appearance."""
    return tuple(dict.fromkeys(vals))


def _protocol_list(protocols_deg, eps_t: tuple) -> tuple:
    """`(eps, theta_z_deg, theta_x_deg)` triples from `(theta_z_deg, theta_x_deg[, eps])`
    items (an item without `eps` stands for one run per `eps` of `eps_t`), checked."""
    if isinstance(protocols_deg, str) or not isinstance(protocols_deg, Sequence | np.ndarray):
        raise ValueError("protocols_deg must be a list of (theta_z_deg, theta_x_deg[, eps]) "
                         f"items, got {protocols_deg!r}")
    out: list[tuple[float, float, float]] = []
    for k, item in enumerate(protocols_deg):
        try:
            vals = [float(v) for v in item]
        except (TypeError, ValueError):
            raise ValueError(f"protocol {k + 1} {item!r}: expected (theta_z_deg, theta_x_deg"
                             "[, eps]), numbers") from None
        if len(vals) not in (2, 3):
            raise ValueError(f"protocol {k + 1} {item!r}: expected (theta_z_deg, theta_x_deg"
                             f"[, eps]), got {len(vals)} numbers")
        model.check_theta(vals[0], f"protocol {k + 1}: theta_z_deg", unit="deg")
        model.check_theta(vals[1], f"protocol {k + 1}: theta_x_deg", unit="deg")
        if len(vals) == 3:
            model.check_eps(vals[2], f"protocol {k + 1}: eps")
        for e in (vals[2:] or eps_t):
            out.append((float(e), vals[0], vals[1]))
    if not out:
        raise ValueError("protocols_deg must not be empty")
    seen: set = set()
    for p in out:
        if p in seen:
            raise ValueError(f"protocol (theta_z {p[1]:g}, theta_x {p[2]:g}) deg at eps "
                             f"{p[0]:g} is listed twice")
        seen.add(p)
    return tuple(out)


def study_params(eps: Sequence[float] = PAPER_EPS,  # noqa: C901
                 theta_z_deg: Sequence[float] = PAPER_THETA_DEG,
                 theta_x_deg: Sequence[float] | None = None,
                 n_shells: int = PAPER_SHELLS,
                 rbar: Sequence[float] | None = None,
                 periods: int = 200, N: int = 14, M: int = 10,
                 method: Method | str = "exact", *,
                 protocols_deg: Sequence | None = None) -> StudyParams:
    """Validated study parameters (the paper's study by default).

    **Arguments:**

    - `eps`: layer depths in `(0, 1)` (distinct).
    - `theta_z_deg`, `theta_x_deg`: angle grids in degrees, `>= 0`, distinct (`theta_x_deg`
      defaults to `theta_z_deg`); not used with `protocols_deg`.
    - `protocols_deg`: a list of protocols instead of the grid: items
      `(theta_z_deg, theta_x_deg)` (run at every `eps`) or `(theta_z_deg, theta_x_deg,
      eps)`; e.g. the diagonal `[(t, t) for t in theta_grid()]`. Only these runs are
      computed; the store's axes are the values that occur.
    - `n_shells`: number of the paper's shells per `eps` (`paper_rbar`), used unless `rbar`.
    - `rbar`: explicit shells, the same for every `eps`, each in `(max(eps), 1)`.
    - `periods`, `N`, `M`: whole numbers `>= 1` (`periods >= 2`).
    - `method`: a `Method` (e.g. `Diffrax(rtol=1e-8)`) or a registry name (`METHODS`);
      every run is `mixing.intensity_curve` with it.

    **Raises:** `ValueError` with a one-line message for every invalid argument.
    """
    eps_t = _floats(eps, "eps")
    for e in eps_t:
        model.check_eps(e)
    plist = None
    if protocols_deg is not None:
        plist = _protocol_list(protocols_deg, eps_t)
        eps_t = _unique(p[0] for p in plist)
        tz = _unique(p[1] for p in plist)
        tx = _unique(p[2] for p in plist)
        if len(plist) == len(eps_t) * len(tz) * len(tx):
            plist = None  # the list is a full grid: stored as one
    else:
        tz = _floats(theta_z_deg, "theta_z")
        tx = tz if theta_x_deg is None else _floats(theta_x_deg, "theta_x")
        for name, vals in (("theta_z_deg", tz), ("theta_x_deg", tx)):
            for v in vals:
                model.check_theta(v, name, unit="deg")
    if rbar is None:
        n_shells = model.check_int(n_shells, "number of shells", 1)
        rb = tuple(paper_rbar(e, n_shells) for e in eps_t)
        for e, r in zip(eps_t, rb, strict=True):
            if r[0] >= 1.0:
                raise ValueError(f"eps = {e:g}: the paper's shells start at eps + 0.1 >= 1")
    else:
        r = _floats(rbar, "rbar")
        for e in eps_t:
            bad = [v for v in r if not (e < v < 1.0)]
            if bad:
                raise ValueError(f"rbar must lie in (eps, 1) for every eps; eps = {e:g} "
                                 f"has {bad}")
        rb = tuple(r for _ in eps_t)
    periods = model.check_int(periods, "periods", 2)  # a tau-bias fit needs >= 3 samples
    N = model.check_int(N, "N", 1)
    M = model.check_int(M, "M", 1)
    m = _check_method(method)
    return StudyParams(eps_t, tz, tx, rb, periods, N, M, m, plist)


def _check_method(method) -> Method:
    """`method` as a `Method` the store can record: a registry method whose registry name
    and recorded options build it again (`ValueError` otherwise)."""
    try:
        m = as_method(method)
    except TypeError as e:
        raise ValueError(str(e)) from None
    opts = _method_options(m)
    try:
        json.dumps(opts)
    except TypeError:
        raise ValueError(f"method {m.describe()!r}: its options must be numbers or strings "
                         f"to be stored, got {opts!r}") from None
    if METHODS.get(m.name) is not type(m) or method_from_name(m.name, **opts) != m:
        raise ValueError(f"method {m.describe()!r} cannot be recorded in a study store "
                         f"(not rebuilt from its registry name and options)")
    return m


def params_from_dict(d: dict) -> StudyParams:
    """The `StudyParams` of a store's parameter dictionary; the method is rebuilt from its
    registry name and options (stores of every version)."""
    prot = d.get("protocols")
    return StudyParams(tuple(d["eps"]), tuple(d["theta_z_deg"]), tuple(d["theta_x_deg"]),
                       tuple(tuple(r) for r in d["rbar"]), d["periods"], d["N"], d["M"],
                       method_from_name(d["method"], **d.get("solver_opts", {})),
                       None if prot is None else tuple(tuple(p) for p in prot))


def study_params_of(store) -> StudyParams:
    """The `StudyParams` recorded in a store."""
    return params_from_dict(_store.read_store_params(store))


def stored_params_dict(store, params: StudyParams) -> dict:
    """The parameter dictionary to open `store` with: `params.to_dict()`, with the stored
    method entry where it builds the same `Method` (a store records the options it was
    given, which may include defaults), so such a store resumes and extends."""
    d = params.to_dict()
    if not os.path.exists(os.fspath(store)):
        return d
    try:
        old = _store.read_store_params(store)
        same = method_from_name(old["method"], **old.get("solver_opts", {})) == params.method
    except (ValueError, TypeError, KeyError):
        return d  # not a study store, or another method: the store's check says so
    if same:
        d["method"], d["solver_opts"] = old["method"], old.get("solver_opts", {})
    return d
