"""Ways of computing the period map, as objects with one contract, and their registry.

Every method is a frozen `equinox.Module` whose fields are its options, with

- `period_map(points, protocol, periods=1) -> IntegrationResult`, and
- `rotate(points, axis, eps, theta) -> IntegrationResult`,

both checked, NumPy out, failed points NaN and flagged (never silently wrong). The methods:

| name | class | what |
|---|---|---|
| `"exact"` | `Exact(math="fast")` | the closed-form map (`core.exact`) |
| `"diffrax"` | `Diffrax(solver="tsit5", rtol, atol, events=True, dt=None,
                         ...)` | diffrax with event location (`diffrax_ivp`) |
| `"scipy"` | `Scipy(method="DOP853", rtol,
                     atol)` | scipy `solve_ivp` with terminal events (`scipy_ivp`) |
| `"rigid"` | `Rigid(backend="exact")` | solid-body rotation, no flowing layer (`rigid`) |
| `"pwi"` | `PWI()` | the zero-thickness limit: cutting and shuffling on the shell (`pwi`) |
| `"sde"` | `SDE(D, where="layer", solver="heun", dt=0.01,
                 seed=0)` | collisional diffusion: the field plus Brownian motion
                           (`effects.diffusion`) |
| `"split"` | `Split(D, where="layer", dt=0.05,
                   seed=0)` | Fickian diffusion by Strang splitting: exact advection and
                             reflected Gaussian steps (`effects.splitting`) |

`METHODS` maps the names used in scene files and on the command line to the classes;
`method_from_name(name, **options)` builds one, with a one-line error for an unknown name
or option. Code that takes "a method" accepts a `Method` or a name (`as_method`). No other
module dispatches on a method's name.
"""

from __future__ import annotations

import abc
import dataclasses
import difflib
import functools
import time
from typing import ClassVar

import equinox as eqx
import numpy as np
from jaxtyping import ArrayLike, Float

from tumbler_ode.core import exact as _exact
from tumbler_ode.core import model
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators.result import IntegrationResult, empty_result

#: Points of the tumbler: any leading batch shape, then (x, y, z).
Points = Float[ArrayLike, "*batch 3"]
#: A real scalar (a Python float, a NumPy or JAX 0-d array).
Scalar = Float[ArrayLike, ""]

__all__ = ["Method", "Exact", "Diffrax", "Scipy", "Rigid", "PWI", "SDE", "Split", "Segregation",
           "METHODS",
           "method_from_name", "method_options", "method_from_table", "integrator_for_solver",
           "as_method"]


class Method(eqx.Module):
    """A way of computing the blinking map (abstract). Subclasses are final."""

    name: ClassVar[str] = ""
    #: Whether the method has the flowing layer (False: solid-body rotation).
    flowing_layer: ClassVar[bool] = True

    @abc.abstractmethod
    def rotate(self, points: Points, axis: str, eps: Scalar, theta: Scalar
               ) -> IntegrationResult:
        """One rotation about `axis` (`"z"` or `"x"`) by `theta` radians with layer depth
        `eps`. **Returns:** an `IntegrationResult`."""

    @abc.abstractmethod
    def period_map(self, points: Points, protocol: Protocol, periods: int = 1
                   ) -> IntegrationResult:
        """`periods` periods of `protocol`. **Returns:** an `IntegrationResult`."""

    def options(self) -> dict:
        """The method's options (its fields) as a plain dict."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def describe(self) -> str:
        """One line: the name and the options that differ from the defaults."""
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        opts = " ".join(f"{k}={_fmt(v)}" for k, v in self.options().items()
                        if v is not None and v != defaults.get(k))
        return f"{self.name} {opts}".strip()

    def to_dict(self) -> dict:
        """`{"name": ..., **options}` (what a scene file's `[method]` table holds)."""
        return {"name": self.name, **self.options()}

    @property
    def integrated(self) -> bool:
        """Whether the method integrates a velocity field (not a closed form)."""
        return True


def _fmt(v):
    return f"{v:g}" if isinstance(v, float) else str(v)


class Exact(Method):
    """The closed-form map (`tumbler_ode.core.exact`); `math`: `"fast"` (the project's
    vectorised transcendentals) or `"libm"`."""

    math: str = eqx.field(static=True, default="fast")
    name: ClassVar[str] = "exact"

    @property
    def integrated(self) -> bool:
        return False

    def __check_init__(self):
        if self.math not in _exact.MATH:
            raise ValueError(f"math must be one of {tuple(_exact.MATH)}, got {self.math!r}")

    def rotate(self, points, axis, eps, theta):
        t0 = time.perf_counter()
        p = np.asarray(_exact.rotate(points, axis, eps, theta))
        return empty_result(p)._replace(wall_time=time.perf_counter() - t0)

    def period_map(self, points, protocol, periods=1):
        t0 = time.perf_counter()
        p = np.asarray(_exact.period_map(points, protocol, periods))
        return empty_result(p)._replace(wall_time=time.perf_counter() - t0)


class Diffrax(Method):
    """Integration with diffrax and event location at `y = -delta`
    (`tumbler_ode.integrators.diffrax_ivp`; the options are those of its `rotate_with_stats`)."""

    solver: str = eqx.field(static=True, default="tsit5")
    rtol: float = eqx.field(static=True, default=1e-10)
    atol: float = eqx.field(static=True, default=1e-12)
    events: bool = eqx.field(static=True, default=True)
    dt: float | None = eqx.field(static=True, default=None)
    root_finder: str = eqx.field(static=True, default="newton")
    locate: str | None = eqx.field(static=True, default=None)
    name: ClassVar[str] = "diffrax"

    def __check_init__(self):
        from tumbler_ode.integrators import diffrax_ivp

        diffrax_ivp._options(self.solver, self.rtol, self.atol, self.dt, self.events,
                             diffrax_ivp.MAX_STEPS, diffrax_ivp.MAX_SEGMENTS,
                             self.root_finder, self.locate)

    def _kw(self):
        return dict(solver=self.solver, rtol=self.rtol, atol=self.atol, events=self.events,
                    dt=self.dt, root_finder=self.root_finder, locate=self.locate,
                    raise_on_failure=False)

    def rotate(self, points, axis, eps, theta):
        from tumbler_ode.integrators import diffrax_ivp

        t0 = time.perf_counter()
        r = diffrax_ivp.rotate_with_stats(points, axis, eps, theta, **self._kw())
        return r._replace(wall_time=time.perf_counter() - t0)

    def period_map(self, points, protocol, periods=1):
        from tumbler_ode.integrators import diffrax_ivp

        t0 = time.perf_counter()
        r = diffrax_ivp.period_map_with_stats(points, protocol, periods, **self._kw())
        return r._replace(wall_time=time.perf_counter() - t0)


class Scipy(Method):
    """Integration with scipy `solve_ivp` and terminal events
    (`tumbler_ode.integrators.scipy_ivp`); `method` is a `solve_ivp` method."""

    method: str = eqx.field(static=True, default="DOP853")
    rtol: float = eqx.field(static=True, default=1e-10)
    atol: float = eqx.field(static=True, default=1e-12)
    name: ClassVar[str] = "scipy"

    def __check_init__(self):
        from tumbler_ode.integrators import scipy_ivp

        scipy_ivp._check_method(self.method)
        model.check_positive(self.rtol, "rtol")
        model.check_positive(self.atol, "atol")

    def rotate(self, points, axis, eps, theta):
        from tumbler_ode.integrators import scipy_ivp

        return scipy_ivp.rotate_with_stats(points, axis, eps, theta, method=self.method,
                                           rtol=self.rtol,
                                atol=self.atol, raise_on_failure=False)

    def period_map(self, points, protocol, periods=1):
        from tumbler_ode.integrators import scipy_ivp

        return scipy_ivp.period_map_with_stats(points, protocol, periods, method=self.method,
                                    rtol=self.rtol, atol=self.atol, raise_on_failure=False)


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

    def _rotation(self):
        from tumbler_ode.integrators import rigid

        if self.backend == "exact":
            return rigid.rotate
        if self.backend == "diffrax":
            return functools.partial(rigid.rotate_diffrax, solver=self.solver, rtol=self.rtol,
                                     atol=self.atol, dt=self.dt)
        return functools.partial(rigid.rotate_scipy, method=self.solver, rtol=self.rtol,
                                 atol=self.atol)

    def rotate(self, points, axis, eps, theta):
        t0 = time.perf_counter()
        model.check_axis(axis)
        model.check_theta(theta)
        p = self._rotation()(points, axis, theta)
        return empty_result(p)._replace(wall_time=time.perf_counter() - t0)

    def period_map(self, points, protocol, periods=1):
        from tumbler_ode.integrators import rigid

        t0 = time.perf_counter()
        p = rigid.period_map(points, protocol, periods, self._rotation())
        return empty_result(p)._replace(wall_time=time.perf_counter() - t0)

    def describe(self) -> str:
        if self.backend == "exact":
            return "rigid rotation (rotation matrices)"
        solver = self.solver or ("dopri8" if self.backend == "diffrax" else "DOP853")
        dt = f" dt={self.dt:g}" if self.dt is not None else ""
        return (f"{self.backend} {solver} rtol={self.rtol:g} atol={self.atol:g}{dt} "
                "(bulk field everywhere)")

    @property
    def integrated(self) -> bool:
        """Whether the bulk field is integrated (not the rotation matrices)."""
        return self.backend != "exact"


class PWI(Method):
    """The zero-thickness-layer limit: the cut-and-shuffle piecewise isometry of the
    hemispherical shell (`tumbler_ode.integrators.pwi`), the `eps -> 0` limit of the exact
    map. The protocol's layer depths are not used."""

    name: ClassVar[str] = "pwi"

    @property
    def integrated(self) -> bool:
        return False

    def rotate(self, points, axis, eps, theta):
        from tumbler_ode.integrators import pwi

        t0 = time.perf_counter()
        p = pwi.rotate(points, axis, theta)
        return empty_result(p)._replace(wall_time=time.perf_counter() - t0)

    def period_map(self, points, protocol, periods=1):
        from tumbler_ode.integrators import pwi

        t0 = time.perf_counter()
        p = pwi.period_map(points, protocol, periods)
        return empty_result(p)._replace(wall_time=time.perf_counter() - t0)


class SDE(Method):
    """Collisional diffusion: the piecewise field plus `sqrt(2 D) dW` in the flowing layer
    (`where="layer"`) or everywhere, an SDE integrated by diffrax with the fixed step `dt`
    (`tumbler_ode.effects.diffusion`: crossings located, reflection at the walls); `form`
    `"fickian"` (default: the interface reflects the noise, as `Split`; the cross-check of
    `Split`) or `"ito"` (the old reading, stationary density ~ 1/D: the layer drains); `solver`
    one of `diffusion.SOLVERS`; `seed` keys the Brownian paths (tracer `i` of a call uses
    `fold_in(seed, i)`, rotation `m` of it `fold_in(fold_in(seed, i), m)`): the same seed
    gives the same numbers. Failed points cannot occur (every step ends in the half ball)."""

    D: float = eqx.field(static=True, default=0.0)
    where: str = eqx.field(static=True, default="layer")
    solver: str = eqx.field(static=True, default="heun")
    dt: float = eqx.field(static=True, default=0.01)
    seed: int = eqx.field(static=True, default=0)
    form: str = eqx.field(static=True, default="fickian")
    name: ClassVar[str] = "sde"

    def __check_init__(self):
        from tumbler_ode.effects import diffusion

        diffusion._check_options(self.D, self.where, self.solver, self.dt, None, self.form)
        model.check_int(self.seed, "seed", 0)

    def _kw(self):
        return dict(D=self.D, where=self.where, key=self.seed, solver=self.solver, dt=self.dt,
                    form=self.form)

    def rotate(self, points, axis, eps, theta, *, index: int = 0):
        """One rotation about `axis` with Brownian motion. `index` picks the Brownian path
        (tracer `i` uses `fold_in(fold_in(seed, i), 2 index)`): calls with the same index
        draw the same path, so rotation `m` of a run composed by hand must pass
        `index=m`."""
        from tumbler_ode.effects import diffusion

        model.check_axis(axis)
        model.check_theta(theta)
        index = model.check_int(index, "index", 0)
        # one rotation = a period whose other angle is 0 (no steps), with the axis first
        pr = Protocol(eps, eps, theta, 0.0, "zx") if axis == "z" else \
            Protocol(eps, eps, 0.0, theta, "xz")
        t0 = time.perf_counter()
        r = diffusion.period_map(points, pr, 1, first_period=index, **self._kw())
        return empty_result(r.points)._replace(wall_time=time.perf_counter() - t0)

    def period_map(self, points, protocol, periods=1, *, first_period: int = 0):
        """`periods` periods; `first_period`: the index of the first period in the Brownian
        paths (a run streamed period by period passes `first_period=n` for period `n`, and
        then draws the same paths as one call over all periods)."""
        from tumbler_ode.effects import diffusion

        t0 = time.perf_counter()
        r = diffusion.period_map(points, protocol, periods, first_period=first_period,
                                 **self._kw())
        return empty_result(r.points)._replace(wall_time=time.perf_counter() - t0)

    def trajectory(self, points, protocol, periods, *, first_period: int = 0) -> np.ndarray:
        """The points after every period, `(periods + 1, ..., 3)` (NumPy; the same numbers
        as `period_map`)."""
        from tumbler_ode.effects import diffusion

        return diffusion.trajectory(points, protocol, periods, first_period=first_period,
                                    **self._kw()).points

    def with_diffusion(self, D: float) -> SDE:
        """The same method with the diffusion coefficient `D` (a Péclet sweep)."""
        return SDE(D=float(D), where=self.where, solver=self.solver, dt=self.dt,
                   seed=self.seed, form=self.form)

    def describe(self) -> str:
        from tumbler_ode.effects import diffusion

        pe = diffusion.peclet(self.D)
        return (f"sde {self.solver} dt={self.dt:g} D={self.D:g} (Pe = {pe:g}) in the "
                f"{self.where} seed={self.seed} ({self.form})")


class Split(Method):
    """Fickian collisional diffusion, `dc/dt + v.grad c = div(D grad c)`, by Strang
    splitting (`tumbler_ode.effects.splitting`): exact advection by the closed form and
    reflected Gaussian steps, `D` in the flowing layer of the current rotation and 0 in its
    bulk (`where="layer"`: the interface reflects the diffusive flux, a bulk tracer goes to
    its next layer entry in one exact step) or everywhere; `dt` the step (radians of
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
    name: ClassVar[str] = "split"

    def __check_init__(self):
        from tumbler_ode.effects import splitting

        splitting.check_options(self.D, self.where, self.dt)
        model.check_int(self.seed, "seed", 0)

    def _kw(self):
        return dict(D=self.D, where=self.where, key=self.seed, dt=self.dt)

    def rotate(self, points, axis, eps, theta, *, index: int = 0):
        """One rotation about `axis` with diffusion; `index` is the rotation's index in
        the random stream (rotation `m` of a run composed by hand passes `index=m`; the
        rotations of period `n` are `2n` and `2n + 1`)."""
        from tumbler_ode.effects import splitting

        model.check_axis(axis)
        model.check_theta(theta)
        index = model.check_int(index, "index", 0)
        # rotation 2q + j of the stream: a period whose other angle is 0 (no steps)
        first, j = divmod(index, 2)
        pr = _one_rotation(axis, eps, theta, j)
        t0 = time.perf_counter()
        r = splitting.period_map(points, pr, 1, first_period=first, **self._kw())
        return empty_result(r.points)._replace(wall_time=time.perf_counter() - t0)

    def period_map(self, points, protocol, periods=1, *, first_period: int = 0):
        """`periods` periods; `first_period`: the index of the first period in the random
        stream (a run streamed period by period passes `first_period=n` for period `n` and
        gets bitwise the numbers of one call over all periods)."""
        from tumbler_ode.effects import splitting

        t0 = time.perf_counter()
        r = splitting.period_map(points, protocol, periods, first_period=first_period,
                                 **self._kw())
        return empty_result(r.points)._replace(wall_time=time.perf_counter() - t0)

    def trajectory(self, points, protocol, periods, *, first_period: int = 0) -> np.ndarray:
        """The points after every period, `(periods + 1, ..., 3)` (NumPy; bitwise the
        numbers of `period_map`)."""
        from tumbler_ode.effects import splitting

        return splitting.trajectory(points, protocol, periods, first_period=first_period,
                                    **self._kw()).points

    def with_diffusion(self, D: float) -> Split:
        """The same method with the diffusion coefficient `D` (a Péclet sweep)."""
        return Split(D=float(D), where=self.where, dt=self.dt, seed=self.seed)

    def describe(self) -> str:
        pe = 1.0 / self.D if self.D > 0 else float("inf")
        return (f"split (Fickian, Strang) dt={self.dt:g} D={self.D:g} (Pe = {pe:g}) in the "
                f"{self.where} seed={self.seed}")


class Segregation(Method):
    """Size segregation of a bidisperse mixture in the flowing layer on the split diffusion
    scheme (`tumbler_ode.effects.segregation`): large tracers drift toward the free surface
    with `S gdot (1 - c_l)`, small ones away with `-S gdot c_l` (`gdot = 1/eps^2`), `c_l`
    counted on `cells = (n_h, n_d)` cells of the layer, with Fickian diffusion `D` in the
    layer; `fractions = (phi_large, phi_small)`; `dilute = "large"` or `"small"` for the
    dilute limit (every tracer of the dilute species, `w = +-S gdot`). The tracers'
    species come from `species(n)` (the same for every call with `n` tracers and this
    seed). With `S = 0` its numbers are those of `Split(D, "layer", dt, seed)`, bitwise."""

    S: float = eqx.field(static=True, default=0.0)
    D: float = eqx.field(static=True, default=0.0)
    fractions: tuple = eqx.field(static=True, default=(0.5, 0.5))
    cells: tuple = eqx.field(static=True, default=(6, 4))
    dilute: str | None = eqx.field(static=True, default=None)
    dt: float = eqx.field(static=True, default=0.05)
    seed: int = eqx.field(static=True, default=0)
    name: ClassVar[str] = "segregation"

    def __check_init__(self):
        from tumbler_ode.effects import segregation, splitting

        segregation.check_segregation(self.S, self.D, self.fractions, self.cells,
                                      self.dilute)
        splitting.check_options(self.D, "layer", self.dt)
        model.check_int(self.seed, "seed", 0)

    def _kw(self):
        return dict(S=self.S, D=self.D, fractions=self.fractions, cells=self.cells,
                    dilute=self.dilute, key=self.seed, dt=self.dt)

    def species(self, n: int) -> np.ndarray:
        """The species of `n` tracers (`segregation.assign_species`: 1 large, 0 small)."""
        from tumbler_ode.effects import segregation

        return segregation.assign_species(n, self.fractions, self.seed)

    def run(self, points, protocol, periods=1, *, species=None, first_period: int = 0,
            record: bool = False):
        """The full result (`segregation.SegregationResult`: points, species, Péclet
        numbers, counts); `record`: the points after every period."""
        from tumbler_ode.effects import segregation

        f = segregation.trajectory if record else segregation.period_map
        return f(points, protocol, periods, species=species, first_period=first_period,
                 **self._kw())

    def rotate(self, points, axis, eps, theta, *, index: int = 0):
        """One rotation about `axis`; `index` its index in the random stream (as `Split`)."""
        model.check_axis(axis)
        model.check_theta(theta)
        index = model.check_int(index, "index", 0)
        first, j = divmod(index, 2)
        t0 = time.perf_counter()
        r = self.run(points, _one_rotation(axis, eps, theta, j), 1, first_period=first)
        return empty_result(r.points)._replace(wall_time=time.perf_counter() - t0)

    def period_map(self, points, protocol, periods=1, *, first_period: int = 0):
        """`periods` periods (`first_period`: the first period's index in the random
        stream). Note: a run split into blocks of periods draws the same numbers, but the
        concentration couples all tracers, so every call must hold all of them."""
        t0 = time.perf_counter()
        r = self.run(points, protocol, periods, first_period=first_period)
        return empty_result(r.points)._replace(wall_time=time.perf_counter() - t0)

    def trajectory(self, points, protocol, periods, *, first_period: int = 0) -> np.ndarray:
        """The points after every period, `(periods + 1, ..., 3)`."""
        return self.run(points, protocol, periods, first_period=first_period,
                        record=True).points

    def peclet(self, eps: float) -> float:
        """The segregation Péclet number `S / (eps D)` for the layer depth `eps`."""
        from tumbler_ode.effects import segregation

        return segregation.peclet(self.S, self.D, eps)

    def describe(self) -> str:
        lim = f" dilute {self.dilute}" if self.dilute else ""
        return (f"segregation S={self.S:g} D={self.D:g} fractions={self.fractions[0]:g}/"
                f"{self.fractions[1]:g} cells={self.cells[0]}x{self.cells[0]}x"
                f"{self.cells[1]}{lim} (split, dt={self.dt:g}, seed={self.seed})")


def _one_rotation(axis, eps, theta, j):
    """A protocol whose rotation `j` (0 or 1) of the period is `theta` about `axis` and the
    other one is 0."""
    first = axis if j == 0 else ("x" if axis == "z" else "z")
    order = "zx" if first == "z" else "xz"
    if axis == "z":
        return Protocol(eps, eps, theta, 0.0, order)
    return Protocol(eps, eps, 0.0, theta, order)


#: The registry: names used in scene files and on the command line.
METHODS: dict[str, type[Method]] = {c.name: c for c in (Exact, Diffrax, Scipy, Rigid, PWI,
                                                        SDE, Split, Segregation)}


def method_from_name(name: str, **options) -> Method:
    """Build a method from its registry name and options (`ValueError` naming an unknown
    name or option, with a suggestion)."""
    if name not in METHODS:
        near = difflib.get_close_matches(str(name), METHODS, n=1)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise ValueError(f"unknown method {name!r}{hint}: expected one of {tuple(METHODS)}")
    cls = METHODS[name]
    fields = [f.name for f in dataclasses.fields(cls)]
    for k in options:
        if k not in fields:
            near = difflib.get_close_matches(k, fields, n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise ValueError(f"method {name!r} has no option {k!r}{hint}: its options are "
                             f"{fields}")
    return cls(**options)


def method_options(name: str, *, solver: str | None = None, rtol=None, atol=None) -> dict:
    """The options of method `name` from the command line's generic `--solver`, `--rtol`,
    `--atol` (the solver is `solver` for diffrax and rigid, `method` for scipy); `None`s
    are left out. `ValueError` for an unknown name, or options given to the exact map."""
    if name not in METHODS:
        method_from_name(name)  # raises, with a suggestion
    opts: dict[str, object] = {}
    if solver is not None:
        opts["method" if name == "scipy" else "solver"] = solver
    if rtol is not None:
        opts["rtol"] = model.check_positive(rtol, "rtol")
    if atol is not None:
        opts["atol"] = model.check_positive(atol, "atol")
    if name == "exact" and opts:
        raise ValueError("solver, rtol and atol are options of an integrated method "
                         "(diffrax or scipy), not of 'exact'")
    return opts


def method_from_table(table: dict, flowing_layer: bool = True,
                      effects: dict | None = None) -> Method:
    """A method from a scene file's `[method]` table (`kind`, `solver`, `rtol`, `atol`,
    `events`, `dt`, `seed`); with `flowing_layer=False`, solid-body rotation (`Rigid`) with
    that kind as its backend. `effects`: the scene's `[effects]` table (the diffusion
    methods' `diffusion` and `diffusion_where`)."""
    m = dict(table)
    kind = m.pop("kind")
    if kind == "pwi":
        return PWI()
    if kind == "split":
        from tumbler_ode.effects import splitting

        e = effects or {}
        return Split(D=float(e.get("diffusion", 0.0)), where=e.get("diffusion_where", "layer"),
                     dt=float(m.get("dt") or splitting.DT_DEFAULT), seed=int(m.get("seed", 0)))
    if kind == "sde":
        e = effects or {}
        return SDE(D=float(e.get("diffusion", 0.0)), where=e.get("diffusion_where", "layer"),
                   solver=m.get("solver") or "heun", dt=float(m.get("dt") or 0.01),
                   seed=int(m.get("seed", 0)))
    if not flowing_layer:
        if kind == "exact":
            return Rigid()
        return Rigid(backend=kind, solver=m.get("solver"), rtol=m["rtol"], atol=m["atol"],
                     dt=m.get("dt"))
    opts = method_options(kind, solver=m.get("solver"), rtol=m.get("rtol"),
                          atol=m.get("atol"))
    if kind == "diffrax":
        opts["events"] = m.get("events", True)
        if m.get("dt") is not None:
            opts["dt"] = m["dt"]
    return method_from_name(kind, **opts)


def integrator_for_solver(solver: str, rtol, atol, *, events: bool = True, dt=None
                          ) -> Method:
    """The integrator that has a solver of this name (`Diffrax` for a diffrax solver,
    `Scipy` for a `solve_ivp` method), as the CLI's `compare --solver` names them."""
    from tumbler_ode.integrators import diffrax_ivp, scipy_ivp

    if solver in scipy_ivp.METHODS:
        return Scipy(method=solver, rtol=rtol, atol=atol)
    if solver in diffrax_ivp.SOLVERS:
        return Diffrax(solver=solver, rtol=rtol, atol=atol, events=events, dt=dt)
    raise ValueError(f"unknown solver {solver!r}: expected one of "
                     f"{diffrax_ivp.SOLVERS + scipy_ivp.METHODS}")


def as_method(method: Method | str | None, default: str = "exact") -> Method:
    """A `Method` from a `Method`, a registry name or `None` (the default method)."""
    if method is None:
        return method_from_name(default)
    if isinstance(method, Method):
        return method
    if isinstance(method, str):
        return method_from_name(method)
    raise TypeError(f"method must be a tumbler_ode Method or one of {tuple(METHODS)}, got "
                    f"{type(method).__name__}")
