"""Numerical integration of the piecewise field: `diffrax_ivp`, `scipy_ivp`, `rigid`, `pwi`,
the result type (`result`), and `compare` (exact against integrated). The method objects
and their registry are `tumbler_ode.methods`."""
