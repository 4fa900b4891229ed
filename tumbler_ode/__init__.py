"""tumbler_ode: the continuum model of granular flow in a half-full blinking spherical tumbler.

Modules, in dependency order:

- `model`: the layer depth, region test, piecewise velocity field and domain checks;
- `exact`: the closed-form solution (`rotate`, `period_map`, `trajectory`, `orbit`);

Importing the package enables float64 in JAX (`jax_enable_x64`): every result of this
project claims reference accuracy.
"""

import jax

jax.config.update("jax_enable_x64", True)

from . import exact, model  # noqa: E402

__version__ = "0.1.0"

__all__ = ["exact", "model", "__version__"]
