"""Numerical integration of the piecewise field: `diffrax_ivp`, `scipy_ivp`, `rigid`, the method
objects and registry (`methods`), and `compare` (exact against integrated)."""
