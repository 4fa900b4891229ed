"""The contract of a method: the abstract `Method` that every method implements.

A method is a frozen `equinox.Module` whose fields are its options. Abstract or final (as
equinox): `Method` declares what a method does (`rotate`, `period_map`, `trajectory`,
`integrated`, `describe`) and what it can do (its class constants); every method is a final
class that implements all of it and overrides nothing concrete. Every call is checked and
returns an `IntegrationResult` (NumPy, failed points NaN and flagged). The stochastic methods
key their random numbers by `seed` and by the index of the first period (`first_period`) or
rotation (`index`), so that a run streamed period by period draws the numbers of one call;
the deterministic methods accept both and ignore them.
"""

from __future__ import annotations

import abc
import dataclasses
import time
import typing
from typing import ClassVar

import equinox as eqx
import numpy as np
from jaxtyping import ArrayLike, Float

from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators.result import IntegrationResult, combine, empty_result

#: Points of the tumbler: any leading batch shape, then (x, y, z).
Points = Float[ArrayLike, "*batch 3"]
#: A real scalar (a Python float, a NumPy or JAX 0-d array).
Scalar = Float[ArrayLike, ""]

__all__ = ["Method", "CountsSteps", "Points", "Scalar", "describe_options", "timed",
           "trajectory_by_periods",
           "closed_form_trajectory", "one_rotation_protocol"]


class Method(eqx.Module):
    """A way of computing the blinking map (abstract; every subclass is final)."""

    #: The registry name (`methods.METHODS`), as scene files and the command line spell it.
    name: eqx.AbstractClassVar[str]
    #: A fixed description for a scene's summaries and titles ("": `describe()`).
    summary: ClassVar[str] = ""
    #: Whether the method has the flowing layer (False: solid-body rotation).
    flowing_layer: ClassVar[bool] = True
    #: Whether the method reads the protocol's layer depths (False: the zero-thickness limit).
    uses_layer_depth: ClassVar[bool] = True
    #: Whether its numbers are those of the closed-form map `core.exact` (analysis may then
    #: use the exact map's compiled kernels in its place).
    is_exact_map: ClassVar[bool] = False
    #: Whether it is a closed-form map (no solver, tolerances or step to choose).
    closed_form: ClassVar[bool] = False
    #: Whether it draws random numbers, keyed by its `seed` and by `first_period`/`index`.
    is_stochastic: ClassVar[bool] = False
    #: Whether it is a diffusion method with a coefficient `D`, a region `where` and
    #: `with_diffusion(D)` (the same method at another Péclet number).
    diffuses: ClassVar[bool] = False
    #: Whether its calls run compiled code (the first call of a shape compiles: time a
    #: second call).
    compiled: ClassVar[bool] = False
    #: Whether `trajectory` runs all periods in one call (one compilation, one random
    #: stream) rather than period by period.
    one_call_trajectory: ClassVar[bool] = False
    #: Whether its stated rate (`guard.RATES`) counts time steps rather than rotations: it
    #: then has `steps_per_rotation(protocol)`, the steps a rotation takes on average.
    counts_steps: ClassVar[bool] = False

    @abc.abstractmethod
    def rotate(self, points: Points, axis: str, eps: Scalar, theta: Scalar, *,
               index: int = 0) -> IntegrationResult:
        """One rotation about `axis` (`"z"` or `"x"`) by `theta` radians with layer depth
        `eps`; `index`: the rotation's index in the random stream of a stochastic method
        (rotation `m` of a run composed by hand passes `index=m`; ignored by the
        deterministic methods). **Returns:** an `IntegrationResult`."""

    @abc.abstractmethod
    def period_map(self, points: Points, protocol: Protocol, periods: int = 1, *,
                   first_period: int = 0) -> IntegrationResult:
        """`periods` periods of `protocol`; `first_period`: the index of the first period in
        the random stream of a stochastic method (a run streamed period by period passes
        `first_period=n` for period `n`; ignored by the deterministic methods).
        **Returns:** an `IntegrationResult`."""

    @abc.abstractmethod
    def trajectory(self, points: Points, protocol: Protocol, periods: int, *,
                   first_period: int = 0) -> IntegrationResult:
        """`period_map` keeping the points after every period: `points` of the result has
        shape `(periods + 1, ..., 3)` (index 0: the input), the statistics are per point,
        summed over the periods. **Returns:** an `IntegrationResult`."""

    @property
    @abc.abstractmethod
    def integrated(self) -> bool:
        """Whether the method integrates a velocity field (not a closed form)."""

    @abc.abstractmethod
    def describe(self) -> str:
        """One line: the name and the options that differ from the defaults."""

    def options(self) -> dict:
        """The method's options (its fields) as a plain dict."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def to_dict(self) -> dict:
        """`{"name": ..., **options}` (what a scene file's `[method]` table holds)."""
        return {"name": self.name, **self.options()}


class CountsSteps(typing.Protocol):
    """What a method with `counts_steps` has beside the contract."""

    def steps_per_rotation(self, protocol: Protocol) -> float:
        """The time steps a rotation of `protocol` takes on average."""
        ...


def _fmt(v):
    return f"{v:g}" if isinstance(v, float) else str(v)


def describe_options(method: Method) -> str:
    """`describe` of a method that says nothing more than its options: the name and the
    options that differ from the defaults."""
    defaults = {f.name: f.default for f in dataclasses.fields(method)}
    opts = " ".join(f"{k}={_fmt(v)}" for k, v in method.options().items()
                    if v is not None and v != defaults.get(k))
    return f"{method.name} {opts}".strip()


def timed(points, t0: float) -> IntegrationResult:
    """A successful zero-cost result for `points` (a closed form) timed from `t0`."""
    return empty_result(points)._replace(wall_time=time.perf_counter() - t0)


def trajectory_by_periods(method: Method, points, protocol: Protocol, periods: int
                          ) -> IntegrationResult:
    """The trajectory of a deterministic method as `periods` calls of its `period_map`
    (one period each; a failed point stays NaN and is not integrated again)."""
    t0 = time.perf_counter()
    p = np.asarray(points, dtype=np.float64)
    r = empty_result(p)
    out = [p]
    for _ in range(int(periods)):
        alive = np.asarray(r.success)
        if alive.any():
            r = combine(r, method.period_map(r.points[alive], protocol, 1), alive)
        out.append(r.points)
    return r._replace(points=np.stack(out), wall_time=time.perf_counter() - t0)


def closed_form_trajectory(traj, t0: float) -> IntegrationResult:
    """A successful zero-cost trajectory result (`traj`: `(periods + 1, ..., 3)`)."""
    traj = np.asarray(traj, dtype=np.float64)
    return empty_result(traj[0])._replace(points=traj, wall_time=time.perf_counter() - t0)


def one_rotation_protocol(axis: str, eps, theta, j: int) -> Protocol:
    """A protocol whose rotation `j` (0 or 1) of the period is `theta` about `axis` and the
    other one is 0 (one rotation as a period of a method's stream)."""
    first = axis if j == 0 else ("x" if axis == "z" else "z")
    order = "zx" if first == "z" else "xz"
    if axis == "z":
        return Protocol(eps, eps, theta, 0.0, order)
    return Protocol(eps, eps, 0.0, theta, order)
