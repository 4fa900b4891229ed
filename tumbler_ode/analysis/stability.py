"""Stability class of a periodic orbit of an area-preserving map of the shell, from the
trace of its 2x2 Jacobian (`det = 1`, eigenvalues `lambda, 1/lambda`), and the choices a
user names them by (`--kind` of `orbits`, `kind` of a scene's orbit outputs)."""

from __future__ import annotations

import numpy as np

__all__ = ["KINDS", "PARABOLIC_TOL", "ORBIT_KINDS", "classify_trace"]

#: The four classes: eigenvalues on the unit circle (a centre inside an island), at
#: `+-1`, real positive, real negative (the manifolds swap sides every period).
KINDS = ("elliptic", "parabolic", "hyperbolic", "reflection-hyperbolic")

#: Trace tolerance of the parabolic class: `||tr| - 2| <= PARABOLIC_TOL`. A trace computed
#: by forward-mode autodiff of the exact map at a point with residual `<= 1e-10` is good to
#: far better than this; a generic orbit's trace is not within it.
PARABOLIC_TOL = 1e-6

#: A user's choice of orbits -> the classes it takes.
ORBIT_KINDS = {"elliptic": ("elliptic",),
               "hyperbolic": ("hyperbolic", "reflection-hyperbolic"),
               "any": KINDS}


def classify_trace(trace, tol: float = PARABOLIC_TOL):
    """Stability class from the trace of a 2x2 area-preserving Jacobian: `"elliptic"`
    (`|tr| < 2`), `"hyperbolic"` (`tr > 2`), `"reflection-hyperbolic"` (`tr < -2`) or
    `"parabolic"` (`||tr| - 2| <= tol`). Works on scalars and arrays (NumPy strings)."""
    t = np.asarray(trace, dtype=np.float64)
    out = np.where(np.abs(np.abs(t) - 2.0) <= tol, "parabolic",
                   np.where(np.abs(t) < 2.0, "elliptic",
                            np.where(t > 2.0, "hyperbolic", "reflection-hyperbolic")))
    return str(out) if out.ndim == 0 else out
