"""The finite-time Lyapunov exponent (FTLE) of the shell map on the equal-area grid of a
shell's bulk zone, and the regular (unmixed) area it implies.

One FTLE: `dynamics.ftle` (`log sigma_max` of the tangent map of `n` periods restricted to
the shell, accumulated with QR renormalisation, so long times do not overflow) at the cell
centres of one grid: `n_phi x n_y` cells even in longitude `phi = atan2(x, z)` and in height
`y` over `[-Rbar, y_c]`, equal in area (the binning chart of docs/MODEL.md), so fractions of
cells are fractions of the bulk zone's area. `regular_fraction` and `island_area` read the
field: cells with FTLE below `2 log(n) / n` are regular.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from scipy import ndimage

from tumbler_ode import guard
from tumbler_ode.analysis import dynamics
from tumbler_ode.core import model, shells
from tumbler_ode.core.protocol import Protocol

if TYPE_CHECKING:
    from tumbler_ode.analysis.periodic_orbits import PeriodicOrbit

__all__ = ["FTLEField", "ftle_field", "RegularFraction", "regular_fraction", "island_area"]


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
    - `island`: fraction in the connected low-FTLE regions (islands) that contain an
      elliptic periodic point or one of its orbit images (0 when there are none);
    - `threshold`, `field` (the `FTLEField`), `labels` (island label per grid cell, 0 = none).
    """

    regular: float
    island: float
    threshold: float
    field: FTLEField
    labels: np.ndarray


@guard.interruptible_api  # Ctrl-C ends the compiled call at once
def regular_fraction(rbar, protocol: Protocol, periods: int = 200,
                     threshold: float | None = None, elliptic=None, n_phi: int = 120,
                     n_y: int = 60, *, field: FTLEField | None = None) -> RegularFraction:
    """Fraction of shell `rbar`'s bulk zone covered by regular (non-mixing) orbits.

    A grid point is regular when its FTLE after `periods` periods is below `threshold`
    (default `2 * log(periods) / periods`, 0.053 for 200 periods: the FTLE of a regular orbit
    decays like `log(n)/n` from linear shear, a chaotic one tends to `lambda_1 > 0`; the
    fraction depends on `periods` and `threshold` for weakly chaotic and sticky regions, so
    report them with it). `elliptic`: points
    `(m, 3)` (e.g. the orbits of elliptic periodic points); the connected regular regions
    of the `(phi, y)` grid (periodic in `phi`) that contain one of them make up `island`.
    `field`: an `FTLEField` already computed for this shell and protocol (then `periods`,
    `n_phi`, `n_y` are taken from it and nothing is recomputed).
    """
    eps = shells.check_shell_protocol(rbar, protocol)
    if field is None:
        field = ftle_field(rbar, protocol, periods, n_phi, n_y)
    else:
        if float(field.rbar) != float(rbar) or field.protocol != protocol:
            raise ValueError("field was computed for another shell or protocol "
                             f"(rbar={field.rbar}, {field.protocol})")
        periods, (n_y, n_phi) = field.periods, field.ftle.shape
    thr = 2.0 * np.log(periods) / periods if threshold is None else float(threshold)
    reg = field.ftle < thr
    lab, nlab = ndimage.label(reg)
    # join labels across the periodic phi boundary
    for a, b in zip(lab[:, 0], lab[:, -1], strict=True):
        if a and b and a != b:
            lab[lab == b] = a
    island = np.zeros_like(reg)
    if elliptic is not None and len(elliptic):
        e = np.asarray(elliptic, dtype=np.float64).reshape(-1, 3)
        yc = float(shells.y_c(rbar, eps))
        e = e[e[:, 1] <= yc]
        if len(e):
            phi_e = np.arctan2(e[:, 0], e[:, 2])
            j = np.clip(((phi_e + np.pi) / (2 * np.pi) * n_phi).astype(int), 0, n_phi - 1)
            k = np.clip(((e[:, 1] + rbar) / (yc + rbar) * n_y).astype(int), 0, n_y - 1)
            ids = {int(lab[kk, jj]) for kk, jj in zip(k, j, strict=True)} - {0}
            island = np.isin(lab, list(ids))
    return RegularFraction(float(reg.mean()), float(island.mean()), thr, field,
                           np.where(island, lab, 0))


def island_area(field: FTLEField, orbit: PeriodicOrbit, threshold: float | None = None
                ) -> tuple[float, np.ndarray]:
    """Area of the regular island around the points of an (elliptic) orbit, from an FTLE
    field: the connected regions of cells with FTLE below `threshold` (longitude periodic)
    that contain an orbit point's cell. Orbit points in the layer cap are not on the grid
    and do not count.

    **Arguments:** an `FTLEField` (`ftle_field`) and a `PeriodicOrbit` of the same shell;
    `threshold` (per period; default `2 log(periods) / periods`, twice the growth of a
    regular orbit's tangent vector, linear in `n`).

    **Returns:** `(area, mask)`: the island area (absolute, the same units as
    `shells.bulk_area`) and the `(n_y, n_phi)` boolean mask of its cells.
    """
    if not isinstance(field, FTLEField):
        raise ValueError(f"field must be an FTLEField (from ftle_field), got "
                         f"{type(field).__name__}")
    if threshold is None:
        threshold = 2.0 * math.log(field.periods) / field.periods
    threshold = model.check_positive(threshold, "threshold")
    reg = field.ftle < threshold
    n_y, n = reg.shape
    # periodic in longitude: label a copy with the grid repeated once to the right
    lab, _ = ndimage.label(np.concatenate([reg, reg], axis=1))
    # merge labels that meet across the seam
    a, b = lab[:, :n], lab[:, n:]
    for u, v in {(int(x), int(y)) for x, y in zip(a[reg].ravel(), b[reg].ravel(),
                                                      strict=True)}:
        if u != v:
            lab[lab == v] = u
    lab = lab[:, :n]
    mask = np.zeros_like(reg)
    dy = field.y[1] - field.y[0]
    dphi = field.phi[1] - field.phi[0]
    for q, layer in zip(orbit.points, orbit.in_layer, strict=True):
        if layer:
            continue
        j = int(np.clip(np.floor((np.arctan2(q[0], q[2]) + np.pi) / dphi), 0, n - 1))
        i = int(np.clip(np.floor((q[1] - field.y[0] + 0.5 * dy) / dy), 0, n_y - 1))
        if lab[i, j]:
            mask |= lab == lab[i, j]
    return float(mask.sum() * field.cell_area), mask
