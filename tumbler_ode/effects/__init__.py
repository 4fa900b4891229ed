"""Effects that a scene can add to the kinematic model of `tumbler_ode.core`.

- `diffusion`: isotropic Brownian motion with coefficient `D` (in the flowing layer only,
  or everywhere) added to the piecewise field, integrated as an SDE with diffrax
  (`diffrax.VirtualBrownianTree`, event location at `y = -delta`, reflection at the wall
  and at the free surface).

The zero-thickness-layer limit (cutting and shuffling) is a *method*, not an effect:
`tumbler_ode.integrators.pwi`.

Nothing here is imported by `import tumbler_ode`; a computation that does not ask for an
effect never imports its module (and so never builds an SDE term or a Brownian tree).
"""

__all__ = ["diffusion"]
