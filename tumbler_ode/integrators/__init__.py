"""Numerical integration of the piecewise field: `diffrax_ivp`, `scipy_ivp`, `rigid`, `pwi`,
and the result type (`result`). The method objects and their registry are
`tumbler_ode.methods`; exact against integrated is `tumbler_ode.analysis.compare`."""
