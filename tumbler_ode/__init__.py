"""tumbler_ode: the continuum model of granular flow in a half-full blinking spherical tumbler.

Modules, in dependency order (each imports only modules above it):

- `model`: layer depth, region test, piecewise velocity field, input checks;
- `fastmath`: vectorisable float64 `atan2`/`sincos` used by the exact map;
- `exact`: the closed-form solution (`rotate`, `period_map`, `trajectory`, `orbit`, `crossings`);
- `mpref`: 50-digit mpmath reference of the closed form;
- `integrate`: diffrax integration with event location at `y = -delta`;
- `reference`: the scipy `solve_ivp` baseline with terminal events;
- `compare`: exact versus integrated errors, crossing counts and cost;
- `shells`, `mixing`, `plotting`: shells, intensity of segregation, tau-bias fits, figures;
- `study`, `store`, `study_plots`: the parametric study on Dask into a resumable zarr store;
- `dynamics`: Jacobians, Lyapunov exponents, FTLE, periodic points;
- `volume`: the non-symmetric tumbler (mixing in the volume);
- `scenes`: declarative experiments; `validate`: the validation suite; `cli`: `tumbler-ode`.

`import tumbler_ode` imports only `model` and `exact` (fast); import the others by name
(`from tumbler_ode import integrate, mixing`). Importing the package enables float64 in JAX
(`jax_enable_x64`): every result of this project claims reference accuracy.
"""

import jax

jax.config.update("jax_enable_x64", True)

from . import exact, model  # noqa: E402

__version__ = "0.1.0"

__all__ = ["exact", "model", "__version__"]
