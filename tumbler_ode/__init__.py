"""tumbler_ode: the continuum model of granular flow in a half-full blinking spherical tumbler.

The package, in dependency order (each layer imports only the layers above it):

- `core/`: the model and its closed form: `model` (layer depth, regions, the piecewise
  field, input checks), `protocol` (`Protocol`, the one value that describes a blinking
  period), `fastmath`, `exact` (the closed-form map), `mpref` (50-digit reference),
  `shells` (invariant shells, bins, tracers), `hard_places` (the catalogue of hard points);
- `integrators/`: numerical integration of the field: `diffrax_ivp` (diffrax with event
  location at `y = -delta`), `scipy_ivp` (the `solve_ivp` baseline), `rigid` (solid-body
  rotation, no layer), `pwi`, `result` (`IntegrationResult`), `compare`; `effects/`: the
  diffusion and segregation schemes;
- `methods/`: the method objects over one abstract `Method` (`rotate`, `period_map`,
  `trajectory`, each returning an `IntegrationResult`), one file per method, and their
  registry `METHODS`;
- `analysis/`: what is measured on the map: `mixing` (intensity of segregation, tau-bias
  fits), `volume` (mixing in the volume for unequal layers), `dynamics` (Jacobians,
  Lyapunov exponents, FTLE, periodic points);
- `study/`: the parametric study on Dask (`run`), its zarr store (`store`), its figures and
  findings (`plots`);
- `scenes/`: declarative experiments; `plotting`: figures; `guard`: interrupts and bad input;
  `cli/`: the `tumbler-ode` command.

`import tumbler_ode` imports no JAX (it is fast: the command line's `--help` needs none of
the numerical stack); `exact`, `model` and `Protocol` are loaded on first use, and the other
modules are imported by name (`from tumbler_ode.analysis import mixing`). Importing the
package enables float64 in JAX (`jax_enable_x64`) before any JAX computation: at once if
JAX is already imported, else the moment JAX is imported (a one-shot import hook, `float64`).
Every result of this project claims reference accuracy.
"""

import importlib

from tumbler_ode import float64

float64.enable_when_jax_is_imported()

__version__ = "0.1.0"

__all__ = ["Protocol", "exact", "model", "__version__"]


def __getattr__(name: str):
    """`tumbler_ode.exact`, `.model` and `.Protocol`, imported on first use."""
    if name in ("exact", "model"):
        return importlib.import_module(f"tumbler_ode.core.{name}")
    if name == "Protocol":
        return importlib.import_module("tumbler_ode.core.protocol").Protocol
    raise AttributeError(f"module 'tumbler_ode' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
