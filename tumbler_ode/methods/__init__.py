"""Ways of computing the period map, as objects with one contract (`methods.base.Method`),
one file per method, and their registry.

Every method is a frozen `equinox.Module` whose fields are its options, with `rotate`,
`period_map` and `trajectory`, all checked, returning an `IntegrationResult` (NumPy, failed
points NaN and flagged: never silently wrong). The methods:

| name | class | what |
|---|---|---|
| `"exact"` | `Exact(math="fast")` | the closed-form map (`core.exact`) |
| `"diffrax"` | `Diffrax(solver="tsit5", rtol, atol, events=True, dt=None,
                         ...)` | diffrax with event location (`integrators.diffrax_ivp`) |
| `"scipy"` | `Scipy(method="DOP853", rtol,
                     atol)` | scipy `solve_ivp` with terminal events (`integrators.scipy_ivp`) |
| `"rigid"` | `Rigid(backend="exact")` | solid-body rotation, no flowing layer
                                        (`integrators.rigid`) |
| `"pwi"` | `PWI()` | the zero-thickness limit: cutting and shuffling on the shell
                     (`integrators.pwi`) |
| `"sde"` | `SDE(D, where="layer", solver="heun", dt=0.01,
                 seed=0)` | collisional diffusion: the field plus Brownian motion
                           (`effects.diffusion`) |
| `"split"` | `Split(D, where="layer", dt=0.05,
                   seed=0)` | Fickian diffusion by Strang splitting: exact advection and
                             reflected Gaussian steps (`effects.splitting`) |
| `"segregation"` | `Segregation(S, D, ...)` | size segregation on the split scheme
                                              (`effects.segregation`) |

`METHODS` maps the names used in scene files and on the command line to the classes;
`method_from_name(name, **options)` builds one, with a one-line error for an unknown name
or option. Code that takes "a method" accepts a `Method` or a name (`as_method`) and asks
the method what it can do (its class constants: `is_stochastic`, `diffuses`,
`closed_form`, ...); no other module dispatches on a method's name or type.
"""

from __future__ import annotations

import dataclasses
import difflib

from tumbler_ode.core import model
from tumbler_ode.effects import splitting
from tumbler_ode.integrators import diffrax_ivp
from tumbler_ode.methods.base import Method
from tumbler_ode.methods.diffrax import Diffrax
from tumbler_ode.methods.exact import Exact
from tumbler_ode.methods.pwi import PWI
from tumbler_ode.methods.rigid import Rigid
from tumbler_ode.methods.scipy import Scipy
from tumbler_ode.methods.sde import SDE
from tumbler_ode.methods.segregation import Segregation
from tumbler_ode.methods.split import Split

__all__ = ["Method", "Exact", "Diffrax", "Scipy", "Rigid", "PWI", "SDE", "Split", "Segregation",
           "METHODS",
           "method_from_name", "method_options", "method_from_table", "integrator_for_solver",
           "as_method"]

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
    methods' `diffusion`, `diffusion_where` and `diffusion_bulk`). `ValueError` for options
    the method refuses."""
    m = dict(table)
    kind = m.pop("kind")
    if kind == "pwi":
        return PWI()
    if kind == "split":
        e = effects or {}
        return Split(D=float(e.get("diffusion", 0.0)), where=e.get("diffusion_where", "layer"),
                     dt=float(m.get("dt") or splitting.DT_DEFAULT), seed=int(m.get("seed", 0)),
                     D_bulk=float(e.get("diffusion_bulk", 0.0)))
    if kind == "sde":
        e = effects or {}
        return SDE(D=float(e.get("diffusion", 0.0)), where=e.get("diffusion_where", "layer"),
                   solver=m.get("solver") or "heun", dt=float(m.get("dt") or 0.01),
                   seed=int(m.get("seed", 0)), D_bulk=float(e.get("diffusion_bulk", 0.0)))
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
    # imported here: scipy.integrate takes seconds to import (the compare commands only)
    # lazy: scipy.integrate is heavy to import; only the scipy method needs it
    from tumbler_ode.integrators import scipy_ivp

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
