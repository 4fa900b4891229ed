"""`Scipy`: integration with scipy `solve_ivp` and terminal events (`integrators.scipy_ivp`)."""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx

from tumbler_ode.core import model
from tumbler_ode.methods.base import Method, describe_options, trajectory_by_periods

__all__ = ["Scipy"]


def _scipy_ivp():
    # imported on first use: scipy.integrate takes seconds to import, and only this
    # method needs it
    # lazy: scipy.integrate is heavy to import; only the scipy method needs it
    from tumbler_ode.integrators import scipy_ivp

    return scipy_ivp


class Scipy(Method):
    """Integration with scipy `solve_ivp` and terminal events
    (`tumbler_ode.integrators.scipy_ivp`); `method` is a `solve_ivp` method."""

    method: str = eqx.field(static=True, default="DOP853")
    rtol: float = eqx.field(static=True, default=1e-10)
    atol: float = eqx.field(static=True, default=1e-12)
    name: ClassVar[str] = "scipy"

    def __check_init__(self):
        _scipy_ivp()._check_method(self.method)
        model.check_positive(self.rtol, "rtol")
        model.check_positive(self.atol, "atol")

    @property
    def integrated(self) -> bool:
        return True

    def rotate(self, points, axis, eps, theta, *, index=0):
        return _scipy_ivp().rotate_with_stats(points, axis, eps, theta, method=self.method,
                                             rtol=self.rtol, atol=self.atol,
                                             raise_on_failure=False)

    def period_map(self, points, protocol, periods=1, *, first_period=0):
        return _scipy_ivp().period_map_with_stats(points, protocol, periods,
                                                  method=self.method, rtol=self.rtol,
                                                  atol=self.atol, raise_on_failure=False)

    def trajectory(self, points, protocol, periods, *, first_period=0):
        return trajectory_by_periods(self, points, protocol, periods)

    def describe(self) -> str:
        return describe_options(self)
