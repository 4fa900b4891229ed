"""`Diffrax`: integration with diffrax and event location (`integrators.diffrax_ivp`)."""

from __future__ import annotations

import time
from typing import ClassVar

import equinox as eqx
import optimistix as optx

from tumbler_ode.integrators import diffrax_ivp
from tumbler_ode.methods.base import Method, describe_options, trajectory_by_periods

__all__ = ["Diffrax"]


class Diffrax(Method):
    """Integration with diffrax and event location at `y = -delta`
    (`tumbler_ode.integrators.diffrax_ivp`; the options are those of its `rotate_with_stats`)."""

    solver: str = eqx.field(static=True, default="tsit5")
    rtol: float = eqx.field(static=True, default=1e-10)
    atol: float = eqx.field(static=True, default=1e-12)
    events: bool = eqx.field(static=True, default=True)
    dt: float | None = eqx.field(static=True, default=None)
    # a name of `diffrax_ivp.ROOT_FINDERS` / `LOCATE_MODES`, or the strategy object
    root_finder: str | optx.AbstractRootFinder = eqx.field(static=True, default="newton")
    locate: str | diffrax_ivp.AbstractLocate | None = eqx.field(static=True, default=None)
    name: ClassVar[str] = "diffrax"
    compiled: ClassVar[bool] = True

    def __check_init__(self):
        diffrax_ivp.check_options(self.solver, self.rtol, self.atol, self.dt, self.events,
                                  diffrax_ivp.MAX_STEPS, diffrax_ivp.MAX_SEGMENTS,
                                  self.root_finder, self.locate)

    @property
    def integrated(self) -> bool:
        return True

    def _kw(self):
        return dict(solver=self.solver, rtol=self.rtol, atol=self.atol, events=self.events,
                    dt=self.dt, root_finder=self.root_finder, locate=self.locate,
                    raise_on_failure=False)

    def rotate(self, points, axis, eps, theta, *, index=0):
        t0 = time.perf_counter()
        r = diffrax_ivp.rotate_with_stats(points, axis, eps, theta, **self._kw())
        return r._replace(wall_time=time.perf_counter() - t0)

    def period_map(self, points, protocol, periods=1, *, first_period=0):
        t0 = time.perf_counter()
        r = diffrax_ivp.period_map_with_stats(points, protocol, periods, **self._kw())
        return r._replace(wall_time=time.perf_counter() - t0)

    def trajectory(self, points, protocol, periods, *, first_period=0):
        return trajectory_by_periods(self, points, protocol, periods)

    def describe(self) -> str:
        return describe_options(self)
