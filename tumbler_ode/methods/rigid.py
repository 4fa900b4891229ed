"""`Rigid`: solid-body rotation, no flowing layer (`integrators.rigid`)."""

from __future__ import annotations

import functools
import time
from typing import ClassVar

import equinox as eqx

from tumbler_ode.core import model
from tumbler_ode.integrators import rigid
from tumbler_ode.methods.base import Method, timed, trajectory_by_periods

__all__ = ["Rigid"]


class Rigid(Method):
    """Solid-body rotation (no flowing layer): `backend="exact"` (rotation matrices) or
    the bulk field integrated everywhere with `"diffrax"` (solver default `"dopri8"`) or
    `"scipy"` (method default `"DOP853"`)."""

    backend: str = eqx.field(static=True, default="exact")
    solver: str | None = eqx.field(static=True, default=None)
    rtol: float = eqx.field(static=True, default=1e-13)
    atol: float = eqx.field(static=True, default=1e-15)
    dt: float | None = eqx.field(static=True, default=None)
    name: ClassVar[str] = "rigid"
    flowing_layer: ClassVar[bool] = False

    def __check_init__(self):
        if self.backend not in ("exact", "diffrax", "scipy"):
            raise ValueError(f"backend must be 'exact', 'diffrax' or 'scipy', got "
                             f"{self.backend!r}")

    @property
    def integrated(self) -> bool:
        """Whether the bulk field is integrated (not the rotation matrices)."""
        return self.backend != "exact"

    def _rotation(self):
        if self.backend == "exact":
            return rigid.rotate
        if self.backend == "diffrax":
            return functools.partial(rigid.rotate_diffrax, solver=self.solver, rtol=self.rtol,
                                     atol=self.atol, dt=self.dt)
        return functools.partial(rigid.rotate_scipy, method=self.solver, rtol=self.rtol,
                                 atol=self.atol)

    def rotate(self, points, axis, eps, theta, *, index=0):
        t0 = time.perf_counter()
        model.check_axis(axis)
        model.check_theta(theta)
        return timed(self._rotation()(points, axis, theta), t0)

    def period_map(self, points, protocol, periods=1, *, first_period=0):
        t0 = time.perf_counter()
        return timed(rigid.period_map(points, protocol, periods, self._rotation()), t0)

    def trajectory(self, points, protocol, periods, *, first_period=0):
        return trajectory_by_periods(self, points, protocol, periods)

    def describe(self) -> str:
        if self.backend == "exact":
            return "rigid rotation (rotation matrices)"
        solver = self.solver or ("dopri8" if self.backend == "diffrax" else "DOP853")
        dt = f" dt={self.dt:g}" if self.dt is not None else ""
        return (f"{self.backend} {solver} rtol={self.rtol:g} atol={self.atol:g}{dt} "
                "(bulk field everywhere)")
