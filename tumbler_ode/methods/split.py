"""`Split`: Fickian diffusion by Strang splitting (`effects.splitting`)."""

from __future__ import annotations

import time
from typing import ClassVar

import equinox as eqx

from tumbler_ode.core import model
from tumbler_ode.effects import splitting
from tumbler_ode.integrators.result import IntegrationResult
from tumbler_ode.methods.base import (
    Method,
    closed_form_trajectory,
    one_rotation_protocol,
    timed,
)

__all__ = ["Split"]


def _result(r: splitting.SplitResult, t0: float, trajectory: bool) -> IntegrationResult:
    """The `SplitResult` `r` as an `IntegrationResult` (its statistics in the fields of the
    stochastic methods)."""
    base = closed_form_trajectory(r.points, t0) if trajectory else timed(r.points, t0)
    return base._replace(layer_steps=r.layer_steps, refused=r.refused, outside=r.outside,
                         iterations=r.iterations, steps=r.steps)


class Split(Method):
    """Fickian collisional diffusion, `dc/dt + v.grad c = div(D grad c)`, by Strang
    splitting (`tumbler_ode.effects.splitting`): exact advection by the closed form and
    reflected Gaussian steps, `D` in the flowing layer of the current rotation and 0 in its
    bulk (`where="layer"`: the interface reflects the diffusive flux, a bulk tracer goes to
    its next layer entry in one exact step) or everywhere; `D_bulk` (a pytree field, default
    0) the bulk's coefficient with `where="layer"`: `0 < D_bulk != D` takes the skew
    interface rule (`boundaries.skew_step`, `docs/MODEL.md`, "The interface rule when
    `0 < D_B != D_L`"), every tracer diffusing; `dt` the step (radians of
    rotation, shorter than each layer passage `eps*pi`); `seed` keys the random numbers
    (tracer `i` of a call uses the stream `fold_in(seed, i)`, step `k` of rotation `m` its
    counter `m 2^32 + k`): the same seed gives bitwise the same numbers. The diffusion step
    is reversible for the uniform density; the model's advection keeps the density
    `1 - eps^2` in the layer, 1 in the bulk (`docs/MODEL.md`, "Fickian diffusion"), and so
    does the scheme with `where="layer"`. Every step ends in the half ball."""

    D: float = eqx.field(static=True, default=0.0)
    where: str = eqx.field(static=True, default="layer")
    dt: float = eqx.field(static=True, default=0.05)
    seed: int = eqx.field(static=True, default=0)
    D_bulk: float = 0.0
    name: ClassVar[str] = "split"
    is_stochastic: ClassVar[bool] = True
    diffuses: ClassVar[bool] = True
    compiled: ClassVar[bool] = True
    one_call_trajectory: ClassVar[bool] = True
    counts_steps: ClassVar[bool] = True

    def __check_init__(self):
        splitting.check_options(self.D, self.where, self.dt, self.D_bulk)
        model.check_int(self.seed, "seed", 0)

    @property
    def integrated(self) -> bool:
        return True

    def _kw(self):
        return dict(D=self.D, where=self.where, key=self.seed, dt=self.dt,
                    D_bulk=float(self.D_bulk))

    def rotate(self, points, axis, eps, theta, *, index=0):
        """One rotation about `axis` with diffusion; `index` is the rotation's index in
        the random stream (rotation `m` of a run composed by hand passes `index=m`; the
        rotations of period `n` are `2n` and `2n + 1`)."""
        model.check_axis(axis)
        model.check_theta(theta)
        index = model.check_int(index, "index", 0)
        # rotation 2q + j of the stream: a period whose other angle is 0 (no steps)
        first, j = divmod(index, 2)
        pr = one_rotation_protocol(axis, eps, theta, j)
        t0 = time.perf_counter()
        r = splitting.period_map(points, pr, 1, first_period=first, **self._kw())
        return _result(r, t0, trajectory=False)

    def period_map(self, points, protocol, periods=1, *, first_period=0):
        """`periods` periods; `first_period`: the index of the first period in the random
        stream (a run streamed period by period passes `first_period=n` for period `n` and
        gets bitwise the numbers of one call over all periods)."""
        t0 = time.perf_counter()
        r = splitting.period_map(points, protocol, periods, first_period=first_period,
                                 **self._kw())
        return _result(r, t0, trajectory=False)

    def trajectory(self, points, protocol, periods, *, first_period=0):
        """The points after every period, `(periods + 1, ..., 3)` (bitwise the numbers of
        `period_map`)."""
        t0 = time.perf_counter()
        r = splitting.trajectory(points, protocol, periods, first_period=first_period,
                                 **self._kw())
        return _result(r, t0, trajectory=True)

    def steps_per_rotation(self, protocol) -> float:
        """The grid steps a rotation of `protocol` takes on average (`ceil(theta/dt)` per
        rotation, `splitting.estimate`): the unit of the scheme's stated rate."""
        return splitting.estimate(1, protocol, 1, self.dt).maps / 2.0

    def with_diffusion(self, D: float) -> Split:
        """The same method with the diffusion coefficient `D` (a Péclet sweep; `D_bulk`
        scaled by the same factor, so the ratio `D_bulk / D` stays)."""
        D = float(D)
        Db = float(self.D_bulk) * D / self.D if self.D > 0 else 0.0
        return Split(D=D, where=self.where, dt=self.dt, seed=self.seed,
                     D_bulk=Db if D > 0 else 0.0)

    def describe(self) -> str:
        pe = 1.0 / self.D if self.D > 0 else float("inf")
        bulk = f", D_bulk={float(self.D_bulk):g} in the bulk (skew interface)" if (
            splitting.interface_rule(self.D, self.where, self.D_bulk) == "skew") else ""
        return (f"split (Fickian, Strang) dt={self.dt:g} D={self.D:g} (Pe = {pe:g}) in the "
                f"{self.where}{bulk} seed={self.seed}")
