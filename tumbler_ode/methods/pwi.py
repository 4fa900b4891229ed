"""`PWI`: the zero-thickness limit, cutting and shuffling on the shell (`integrators.pwi`)."""

from __future__ import annotations

import time
from typing import ClassVar

from tumbler_ode.integrators import pwi
from tumbler_ode.methods.base import Method, closed_form_trajectory, describe_options, timed

__all__ = ["PWI"]


class PWI(Method):
    """The zero-thickness-layer limit: the cut-and-shuffle piecewise isometry of the
    hemispherical shell (`tumbler_ode.integrators.pwi`), the `eps -> 0` limit of the exact
    map. The protocol's layer depths are not used."""

    name: ClassVar[str] = "pwi"
    uses_layer_depth: ClassVar[bool] = False
    summary: ClassVar[str] = "pwi (cut and shuffle, eps -> 0)"
    closed_form: ClassVar[bool] = True
    compiled: ClassVar[bool] = True
    one_call_trajectory: ClassVar[bool] = True

    @property
    def integrated(self) -> bool:
        return False

    def rotate(self, points, axis, eps, theta, *, index=0):
        t0 = time.perf_counter()
        return timed(pwi.rotate(points, axis, theta), t0)

    def period_map(self, points, protocol, periods=1, *, first_period=0):
        t0 = time.perf_counter()
        return timed(pwi.period_map(points, protocol, periods), t0)

    def trajectory(self, points, protocol, periods, *, first_period=0):
        t0 = time.perf_counter()
        return closed_form_trajectory(pwi.trajectory(points, protocol, periods), t0)

    def describe(self) -> str:
        return describe_options(self)
