"""`SDE`: collisional diffusion as an SDE integrated by diffrax (`effects.diffusion`)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, ClassVar

import equinox as eqx

from tumbler_ode.core import model
from tumbler_ode.integrators.result import IntegrationResult
from tumbler_ode.methods.base import (
    Method,
    closed_form_trajectory,
    one_rotation_protocol,
    timed,
)

if TYPE_CHECKING:
    from tumbler_ode.effects import diffusion

__all__ = ["SDE"]


def _diffusion():
    # imported on first use: a deterministic run never loads the SDE machinery (the
    # scenes' tests check that an exact or PWI scene does not import it)
    # lazy: only the SDE needs it (deterministic runs never import the SDE machinery)
    from tumbler_ode.effects import diffusion

    return diffusion


def _result(r: diffusion.DiffusionResult, t0: float, trajectory: bool) -> IntegrationResult:
    """The `DiffusionResult` `r` as an `IntegrationResult` (its statistics in the fields of
    the stochastic methods; right-hand-side evaluations not counted)."""
    base = closed_form_trajectory(r.points, t0) if trajectory else timed(r.points, t0)
    return base._replace(crossings=r.crossings, nfev=base.nfev - 1, reflections=r.reflections,
                         layer_fraction=r.layer_fraction, outside=r.outside, steps=r.steps)


class SDE(Method):
    """Collisional diffusion: the piecewise field plus `sqrt(2 D) dW` in the flowing layer
    (`where="layer"`) or everywhere, an SDE integrated by diffrax with the fixed step `dt`
    (`tumbler_ode.effects.diffusion`: crossings located, reflection at the walls); `form`
    `"fickian"` (default: the interface reflects the noise, as `Split`; the cross-check of
    `Split`) or `"ito"` (the Itô reading, stationary density ~ 1/D: the layer drains);
    `solver` one of `diffusion.SOLVERS`; `seed` keys the Brownian paths (tracer `i` of a call
    uses `fold_in(seed, i)`, rotation `m` of it `fold_in(fold_in(seed, i), m)`): the same
    seed gives the same numbers. Failed points cannot occur (every step ends in the half
    ball). `D_bulk` (a pytree field, default 0): the bulk's coefficient with
    `where="layer"`; in the Fickian form `0 < D_bulk != D` takes the two-region step of
    `Split` at the grid times (`boundaries.skew_step`)."""

    D: float = eqx.field(static=True, default=0.0)
    where: str = eqx.field(static=True, default="layer")
    solver: str = eqx.field(static=True, default="heun")
    dt: float = eqx.field(static=True, default=0.01)
    seed: int = eqx.field(static=True, default=0)
    form: str = eqx.field(static=True, default="fickian")
    D_bulk: float = 0.0
    name: ClassVar[str] = "sde"
    is_stochastic: ClassVar[bool] = True
    diffuses: ClassVar[bool] = True
    compiled: ClassVar[bool] = True
    one_call_trajectory: ClassVar[bool] = True

    def __check_init__(self):
        _diffusion()._check_options(self.D, self.where, self.solver, self.dt, None, self.form,
                                    self.D_bulk)
        model.check_int(self.seed, "seed", 0)

    @property
    def integrated(self) -> bool:
        return True

    def _kw(self):
        return dict(D=self.D, where=self.where, key=self.seed, solver=self.solver, dt=self.dt,
                    form=self.form, D_bulk=float(self.D_bulk))

    def rotate(self, points, axis, eps, theta, *, index=0):
        """One rotation about `axis` with Brownian motion. `index` picks the Brownian path
        (tracer `i` uses `fold_in(fold_in(seed, i), 2 index)`): calls with the same index
        draw the same path, so rotation `m` of a run composed by hand must pass
        `index=m`."""
        model.check_axis(axis)
        model.check_theta(theta)
        index = model.check_int(index, "index", 0)
        # one rotation = a period whose other angle is 0 (no steps), with the axis first
        pr = one_rotation_protocol(axis, eps, theta, 0)
        t0 = time.perf_counter()
        r = _diffusion().period_map(points, pr, 1, first_period=index, **self._kw())
        return _result(r, t0, trajectory=False)

    def period_map(self, points, protocol, periods=1, *, first_period=0):
        """`periods` periods; `first_period`: the index of the first period in the Brownian
        paths (a run streamed period by period passes `first_period=n` for period `n`, and
        then draws the same paths as one call over all periods)."""
        t0 = time.perf_counter()
        r = _diffusion().period_map(points, protocol, periods, first_period=first_period,
                                    **self._kw())
        return _result(r, t0, trajectory=False)

    def trajectory(self, points, protocol, periods, *, first_period=0):
        """The points after every period, `(periods + 1, ..., 3)` (the same numbers as
        `period_map`)."""
        t0 = time.perf_counter()
        r = _diffusion().trajectory(points, protocol, periods, first_period=first_period,
                                    **self._kw())
        return _result(r, t0, trajectory=True)

    def with_diffusion(self, D: float) -> SDE:
        """The same method with the diffusion coefficient `D` (a Péclet sweep; `D_bulk`
        scaled by the same factor)."""
        D = float(D)
        Db = float(self.D_bulk) * D / self.D if self.D > 0 and D > 0 else 0.0
        return SDE(D=D, where=self.where, solver=self.solver, dt=self.dt,
                   seed=self.seed, form=self.form, D_bulk=Db)

    def describe(self) -> str:
        pe = _diffusion().peclet(self.D)
        bulk = (f", D_bulk={float(self.D_bulk):g} in the bulk" if self.where == "layer"
                and 0.0 < float(self.D_bulk) != self.D else "")
        return (f"sde {self.solver} dt={self.dt:g} D={self.D:g} (Pe = {pe:g}) in the "
                f"{self.where}{bulk} seed={self.seed} ({self.form})")
