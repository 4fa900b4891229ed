"""tumbler_ode: the continuum model of granular flow in a half-full blinking spherical tumbler.

The package, in dependency order (each layer imports only the layers above it):

- `core/`: the model and its closed form: `model` (layer depth, regions, the piecewise
  field, input checks), `protocol` (`Protocol`, the one value that describes a blinking
  period), `fastmath`, `exact` (the closed-form map), `mpref` (50-digit reference),
  `shells` (invariant shells, bins, tracers), `hard_places` (the catalogue of hard points);
- `integrators/`: numerical integration of the field: `diffrax_ivp` (diffrax with event
  location at `y = -delta`), `scipy_ivp` (the `solve_ivp` baseline), `rigid` (solid-body
  rotation, no layer), `methods` (the method objects and their registry: one contract
  `period_map(points, protocol, periods)` for every way of computing the map), `compare`;
- `analysis/`: what is measured on the map: `mixing` (intensity of segregation, tau-bias
  fits), `volume` (mixing in the volume for unequal layers), `dynamics` (Jacobians,
  Lyapunov exponents, FTLE, periodic points);
- `study/`: the parametric study on Dask (`run`), its zarr store (`store`), its figures and
  findings (`plots`);
- `scenes/`: declarative experiments; `plotting`: figures; `guard`: interrupts and bad input;
  `cli/`: the `tumbler-ode` command.

`import tumbler_ode` imports only `core.model`, `core.protocol` and `core.exact` (fast);
import the others by name (`from tumbler_ode.analysis import mixing`). Importing the package
enables float64 in JAX (`jax_enable_x64`): every result of this project claims reference
accuracy.
"""

import jax

jax.config.update("jax_enable_x64", True)

from tumbler_ode import compilation_cache as _cc  # noqa: E402

if _cc.requested_by_environment():   # $TUMBLER_ODE_COMPILE_CACHE names a folder: opt-in
    try:
        _cc.enable()
    except OSError:  # an unusable folder: the command line says so; the library stays quiet
        _cc.disable()

from tumbler_ode.core import exact, model  # noqa: E402
from tumbler_ode.core.protocol import Protocol  # noqa: E402

__version__ = "0.1.0"

__all__ = ["Protocol", "exact", "model", "__version__"]
