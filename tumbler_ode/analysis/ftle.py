"""The finite-time Lyapunov exponent (FTLE) of the shell map on the equal-area grid of a
shell's bulk zone, and the regular (unmixed) area it implies.

One FTLE: `dynamics.ftle` (`log sigma_max` of the tangent map of `n` periods restricted to
the shell, accumulated with QR renormalisation, so long times do not overflow) at the cell
centres of one grid: `n_phi x n_y` cells even in longitude `phi = atan2(x, z)` and in height
`y` over `[-Rbar, y_c]`, equal in area (the binning chart of docs/MODEL.md), so fractions of
cells are fractions of the bulk zone's area. `regular_fraction` reads the field: cells with
FTLE below `2 log(n) / n` are regular. Which regular cells make the island of an elliptic
orbit is `tumbler_ode.analysis.islands` (one criterion: winding about the orbit).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tumbler_ode import guard
from tumbler_ode.analysis import dynamics
from tumbler_ode.core import model, shells
from tumbler_ode.core.protocol import Protocol

__all__ = ["FTLEField", "ftle_field", "RegularFraction", "regular_fraction"]


class FTLEField(NamedTuple):
    """FTLE on an equal-area `(phi, y)` grid of a shell's bulk zone.

    - `phi`: longitudes of the cell centres `(n_phi,)`; `y`: heights `(n_y,)`;
    - `ftle`: array `(n_y, n_phi)` (per period); `points`: the grid points `(n_y, n_phi, 3)`;
    - `rbar`, the `protocol`, `periods`; `cell_area`, the area of one cell.
    """

    phi: np.ndarray
    y: np.ndarray
    ftle: np.ndarray
    points: np.ndarray
    rbar: float
    protocol: Protocol
    periods: int

    @property
    def eps(self) -> float:
        """The protocol's (common) layer depth."""
        return float(self.protocol.eps)

    @property
    def cell_area(self) -> float:
        """The area of every grid cell (`shells.bulk_area / (n_y n_phi)`)."""
        return float(shells.bulk_area(self.rbar, self.eps)) / self.ftle.size


def _area_grid(rbar, eps, n_phi, n_y):
    phi = -np.pi + 2 * np.pi * (np.arange(n_phi) + 0.5) / n_phi
    yc = float(shells.y_c(rbar, eps))
    y = -rbar + (yc + rbar) * (np.arange(n_y) + 0.5) / n_y
    yy, pp = np.meshgrid(y, phi, indexing="ij")
    return phi, y, np.asarray(shells.shell_point(pp, yy, rbar))


@guard.interruptible_api  # Ctrl-C ends the compiled call at once
def ftle_field(rbar, protocol: Protocol, periods: int = 20, n_phi: int = 120,
               n_y: int = 60) -> FTLEField:
    """FTLE map after `periods` periods on the bulk zone of shell `rbar`.

    Grid: cell centres of an even `n_phi x n_y` grid in `(phi, y)` over `[-pi, pi) x
    [-Rbar, y_c]`: uniform in area (the binning chart of MODEL.md), so fractions of grid
    points are fractions of the bulk zone's area.
    """
    eps = shells.check_shell_protocol(rbar, protocol)
    n_phi, n_y = model.check_int(n_phi, "n_phi", 1), model.check_int(n_y, "n_y", 1)
    phi, y, pts = _area_grid(float(rbar), eps, n_phi, n_y)
    f = dynamics.ftle(pts, protocol, periods)
    return FTLEField(phi, y, f, pts, float(rbar), protocol, int(periods))


# --------------------------------------------------------------------------------------
# Regular (unmixed) area from the FTLE field
# --------------------------------------------------------------------------------------


class RegularFraction(NamedTuple):
    """Unmixed area of a shell's bulk zone implied by the FTLE field.

    - `regular`: fraction of the bulk zone's area with `FTLE < threshold` (regular orbits);
    - `threshold`, `field` (the `FTLEField`).

    The island of each elliptic orbit among the regular cells: `islands.orbit_islands`.
    """

    regular: float
    threshold: float
    field: FTLEField


@guard.interruptible_api  # Ctrl-C ends the compiled call at once
def regular_fraction(rbar, protocol: Protocol, periods: int = 200,
                     threshold: float | None = None, n_phi: int = 120, n_y: int = 60, *,
                     field: FTLEField | None = None) -> RegularFraction:
    """Fraction of shell `rbar`'s bulk zone covered by regular (non-mixing) orbits.

    A grid point is regular when its FTLE after `periods` periods is below `threshold`
    (default `2 * log(periods) / periods`, 0.053 for 200 periods: the FTLE of a regular orbit
    decays like `log(n)/n` from linear shear, a chaotic one tends to `lambda_1 > 0`; the
    fraction depends on `periods` and `threshold` for weakly chaotic and sticky regions, so
    report them with it). `field`: an `FTLEField` already computed for this shell and
    protocol (then `periods`, `n_phi`, `n_y` are taken from it and nothing is recomputed).
    """
    shells.check_shell_protocol(rbar, protocol)
    if field is None:
        field = ftle_field(rbar, protocol, periods, n_phi, n_y)
    else:
        if float(field.rbar) != float(rbar) or field.protocol != protocol:
            raise ValueError("field was computed for another shell or protocol "
                             f"(rbar={field.rbar}, {field.protocol})")
        periods = field.periods
    thr = 2.0 * np.log(periods) / periods if threshold is None else float(threshold)
    return RegularFraction(float((field.ftle < thr).mean()), thr, field)
