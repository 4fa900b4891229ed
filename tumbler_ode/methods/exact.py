"""`Exact`: the closed-form map (`tumbler_ode.core.exact`)."""

from __future__ import annotations

import time
from typing import ClassVar

import equinox as eqx
import numpy as np

from tumbler_ode.core import exact as exact_map
from tumbler_ode.methods.base import Method, closed_form_trajectory, describe_options, timed

__all__ = ["Exact"]


class Exact(Method):
    """The closed-form map (`tumbler_ode.core.exact`); `math`: `"fast"` (the project's
    vectorised transcendentals) or `"libm"`."""

    math: str = eqx.field(static=True, default="fast")
    name: ClassVar[str] = "exact"
    is_exact_map: ClassVar[bool] = True
    summary: ClassVar[str] = "exact map"
    closed_form: ClassVar[bool] = True
    compiled: ClassVar[bool] = True
    one_call_trajectory: ClassVar[bool] = True

    def __check_init__(self):
        if self.math not in exact_map.MATH:
            raise ValueError(f"math must be one of {tuple(exact_map.MATH)}, got {self.math!r}")

    @property
    def integrated(self) -> bool:
        return False

    def rotate(self, points, axis, eps, theta, *, index=0):
        t0 = time.perf_counter()
        return timed(np.asarray(exact_map.rotate(points, axis, eps, theta)), t0)

    def period_map(self, points, protocol, periods=1, *, first_period=0):
        t0 = time.perf_counter()
        return timed(np.asarray(exact_map.period_map(points, protocol, periods)), t0)

    def trajectory(self, points, protocol, periods, *, first_period=0):
        t0 = time.perf_counter()
        return closed_form_trajectory(exact_map.trajectory(points, protocol, periods), t0)

    def describe(self) -> str:
        return describe_options(self)
