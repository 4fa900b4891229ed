"""`Segregation`: size segregation of a bidisperse mixture on the split scheme
(`effects.segregation`)."""

from __future__ import annotations

import time
from typing import ClassVar

import equinox as eqx
import numpy as np

from tumbler_ode.core import model
from tumbler_ode.effects import segregation, splitting
from tumbler_ode.integrators.result import IntegrationResult
from tumbler_ode.methods.base import (
    Method,
    closed_form_trajectory,
    one_rotation_protocol,
    timed,
)

__all__ = ["Segregation"]


def _result(r: segregation.SegregationResult, t0: float, trajectory: bool
            ) -> IntegrationResult:
    """The `SegregationResult` `r` as an `IntegrationResult` (its statistics in the fields
    of the stochastic methods)."""
    base = closed_form_trajectory(r.points, t0) if trajectory else timed(r.points, t0)
    return base._replace(species=r.species, layer_steps=r.layer_steps, jumps=r.jumps,
                         outside=r.outside, iterations=r.iterations, steps=r.steps,
                         peclet=r.peclet)


class Segregation(Method):
    """Size segregation of a bidisperse mixture in the flowing layer on the split diffusion
    scheme (`tumbler_ode.effects.segregation`): large tracers drift toward the free surface
    with `S gdot (1 - c_l)`, small ones away with `-S gdot c_l` (`gdot = 1/eps^2`), `c_l`
    counted on `cells = (n_h, n_d)` cells of the layer, with Fickian diffusion `D` in the
    layer; `fractions = (phi_large, phi_small)`; `dilute = "large"` or `"small"` for the
    dilute limit (every tracer of the dilute species, `w = +-S gdot`). The tracers'
    species come from `species(n)` (the same for every call with `n` tracers and this
    seed). With `S = 0` its numbers are those of `Split(D, "layer", dt, seed)`, bitwise.
    The concentration couples all tracers, so every call must hold all of them (a run split
    into blocks of periods draws the same numbers)."""

    S: float = eqx.field(static=True, default=0.0)
    D: float = eqx.field(static=True, default=0.0)
    fractions: tuple = eqx.field(static=True, default=(0.5, 0.5))
    cells: tuple = eqx.field(static=True, default=(6, 4))
    dilute: str | None = eqx.field(static=True, default=None)
    dt: float = eqx.field(static=True, default=0.05)
    seed: int = eqx.field(static=True, default=0)
    name: ClassVar[str] = "segregation"
    is_stochastic: ClassVar[bool] = True
    compiled: ClassVar[bool] = True
    one_call_trajectory: ClassVar[bool] = True

    def __check_init__(self):
        segregation.check_segregation(self.S, self.D, self.fractions, self.cells,
                                      self.dilute)
        splitting.check_options(self.D, "layer", self.dt)
        model.check_int(self.seed, "seed", 0)

    @property
    def integrated(self) -> bool:
        return True

    def _kw(self):
        return dict(S=self.S, D=self.D, fractions=self.fractions, cells=self.cells,
                    dilute=self.dilute, key=self.seed, dt=self.dt)

    def species(self, n: int) -> np.ndarray:
        """The species of `n` tracers (`segregation.assign_species`: 1 large, 0 small)."""
        return segregation.assign_species(n, self.fractions, self.seed)

    def run(self, points, protocol, periods=1, *, species=None, first_period: int = 0,
            record: bool = False) -> segregation.SegregationResult:
        """The full result (`segregation.SegregationResult`: points, species, Péclet
        numbers, counts), for given `species`; `record`: the points after every period."""
        f = segregation.trajectory if record else segregation.period_map
        return f(points, protocol, periods, species=species, first_period=first_period,
                 **self._kw())

    def rotate(self, points, axis, eps, theta, *, index=0):
        """One rotation about `axis`; `index` its index in the random stream (as `Split`)."""
        model.check_axis(axis)
        model.check_theta(theta)
        index = model.check_int(index, "index", 0)
        first, j = divmod(index, 2)
        t0 = time.perf_counter()
        r = self.run(points, one_rotation_protocol(axis, eps, theta, j), 1, first_period=first)
        return _result(r, t0, trajectory=False)

    def period_map(self, points, protocol, periods=1, *, first_period=0):
        """`periods` periods (`first_period`: the first period's index in the random
        stream)."""
        t0 = time.perf_counter()
        r = self.run(points, protocol, periods, first_period=first_period)
        return _result(r, t0, trajectory=False)

    def trajectory(self, points, protocol, periods, *, first_period=0):
        """The points after every period, `(periods + 1, ..., 3)`."""
        t0 = time.perf_counter()
        r = self.run(points, protocol, periods, first_period=first_period, record=True)
        return _result(r, t0, trajectory=True)

    def peclet(self, eps: float) -> float:
        """The segregation Péclet number `S / (eps D)` for the layer depth `eps`."""
        return segregation.peclet(self.S, self.D, eps)

    def describe(self) -> str:
        lim = f" dilute {self.dilute}" if self.dilute else ""
        return (f"segregation S={self.S:g} D={self.D:g} fractions={self.fractions[0]:g}/"
                f"{self.fractions[1]:g} cells={self.cells[0]}x{self.cells[0]}x"
                f"{self.cells[1]}{lim} (split, dt={self.dt:g}, seed={self.seed})")
