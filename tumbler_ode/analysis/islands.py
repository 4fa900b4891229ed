"""Islands you can believe: the regular fraction at several horizons, one island per elliptic
orbit, and a barrier status where regular orbits span the shell.

The FTLE field (`ftle.ftle_field`) says where orbits stretch slowly, but at one horizon
and one threshold it says neither whether the number has converged nor which low-FTLE cells
belong to which island, nor whether a low-FTLE region is an island at all. This module
answers the three questions with the dynamics itself (symmetric protocol, shell `Rbar`):

- **Regular fraction at several horizons.** The fraction `f(n)` of the bulk zone with FTLE
  after `n` periods below `c log(n) / n` (default `c = 2`: a regular orbit's tangent vector
  grows linearly from the shear between invariant curves, so its FTLE is about `log(n)/n`;
  a chaotic one tends to its Lyapunov exponent `lambda > 0`). A weakly chaotic orbit
  (`lambda` small, e.g. small angles) passes for regular until `c log(n)/n < lambda`, so
  `f(n)` falls with `n` until the threshold is below the smallest exponent present. `f` is
  reported at each horizon; it is `converged` when the last two horizons agree within
  `tol`, else `not_converged` (the value is then an upper bound still falling).
- **One island per elliptic orbit: the winding criterion.** A point of the island around
  the point `q` of an elliptic orbit of period `k` lies on an invariant curve that
  encircles `q`, so its iterates under `P^k` turn about `q` (the linearised rotation is
  `arccos(tr/2)/(2 pi)` turns per `k` periods). A point on a curve around another orbit's
  point does not encircle `q`: its angle about `q` stays bounded, its net winding is under
  one turn. The island of an orbit is therefore the regular cells whose `P^k` iterates
  over the horizon wind at least `min_turns` (default 1.5) times about one of its points.
  Connectivity on the grid is not used for this, so islands that touch through sticky
  low-FTLE cells of the chaotic sea stay apart.
  The angle is measured in the tangent plane of the shell at `q` (the azimuth about `q`,
  defined everywhere but at `q` and its antipode); increments are taken in `(-pi, pi]`,
  exact while the true step about `q` is under half a turn, which holds near `q` (the
  rotation number of an elliptic point lies in `(0, 1/2)`).
- **Barrier: the chaotic sea in pieces.** The chaotic cells (FTLE at or above the
  threshold) are split into grid-connected pieces (longitude periodic), and two pieces are
  joined when the trajectory of a cell of one visits a cell of the other during the horizon
  (transport, through the layer cap too, which is not on the grid). A *sea* is a class of
  pieces joined this way; it is *large* when its area is at least `min_area` of the bulk
  zone. An island lies in one sea. Regular orbits that separate two large seas, or a
  regular set that leaves no large sea at all (low FTLE spans the shell), are a **barrier**,
  not an island: the shell is cut by invariant curves into parts that do not exchange.
  This is the case of small angles, e.g. (10, 10) deg at Rbar 0.9, whose Poincare section
  shows curves that cross the shell.

Status words (`IslandReport.status`): `"islands"` (one large sea and at least one
elliptic orbit with an island), `"barrier"` (two or more large seas, or none),
`"no_islands"` (one large sea and no island found). Each `Island.status`: `"island"` (its
cells touch at most one large sea by `CONTACT_CELLS` cells or more), `"barrier"` (two or
more, or there is no large sea), `"unresolved"` (too few cells: smaller than the grid can
show; see `islands`' `min_area`).
Convergence (`IslandReport.convergence`): `"converged"` or `"not_converged"`; each island's
area carries the same test.

The grid is `ftle.ftle_field`'s equal-area `(phi, y)` grid of the bulk zone, so cell
counts are area fractions of the bulk zone.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from tumbler_ode import guard
from tumbler_ode.analysis import ftle, periodic_orbits
from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol

__all__ = [
    "STATUSES",
    "ISLAND_STATUSES",
    "CONVERGENCE",
    "Island",
    "IslandReport",
    "islands",
    "orbit_island",
    "orbit_islands",
    "grid_labels",
    "winding_turns",
    "sea_classes",
]

#: `IslandReport.status` values.
STATUSES = ("islands", "barrier", "no_islands")
#: `Island.status` values.
ISLAND_STATUSES = ("island", "barrier", "unresolved")
#: `IslandReport.convergence` and `Island.convergence` values.
CONVERGENCE = ("converged", "not_converged")
#: Grid cells of contact with a sea that make an island border it (fewer: a corner).
CONTACT_CELLS = 3


class Island(NamedTuple):
    """The island of one elliptic orbit.

    - `orbit`: the `PeriodicOrbit`;
    - `area`: fraction of the bulk zone in the island at the last horizon; `areas`: the
      same at each horizon;
    - `status`: `"island"`, `"barrier"` or `"unresolved"` (module docstring);
    - `convergence`: `"converged"` when the last two areas agree within the report's `tol`;
    - `seas`: number of large seas its cells touch (at least `CONTACT_CELLS` neighbour
      cells each, last horizon);
    - `mask`: `(n_y, n_phi)` boolean, its cells at the last horizon;
    - `shared`: indices (in `IslandReport.islands`) of the orbits whose island shares at
      least half of the smaller one's cells with this one: curves that encircle both
      orbits' points (one island around two orbits, e.g. one of them in the layer cap).
    """

    orbit: periodic_orbits.PeriodicOrbit
    area: float
    areas: tuple[float, ...]
    status: str
    convergence: str
    seas: int
    mask: np.ndarray
    shared: tuple[int, ...] = ()

    def to_dict(self) -> dict:
        """Plain JSON data (the mask left out)."""
        return dict(period=int(self.orbit.period), trace=float(self.orbit.trace),
                    points=np.asarray(self.orbit.points).tolist(), area=self.area,
                    areas=list(self.areas), status=self.status,
                    convergence=self.convergence, seas=self.seas, shared=list(self.shared))


class IslandReport(NamedTuple):
    """What `islands` finds on one shell.

    - `horizons`, `thresholds`: the FTLE horizons (periods) and thresholds used;
    - `regular`: regular fraction of the bulk zone at each horizon;
    - `convergence`: `"converged"` / `"not_converged"` (last two horizons within `tol`);
      `change`: `regular[-1] - regular[-2]`;
    - `status`: `"islands"`, `"barrier"` or `"no_islands"`;
    - `seas`: areas (fractions) of the large seas at the last horizon, largest first;
    - `islands`: one `Island` per elliptic orbit;
    - `fields`: the `FTLEField` of each horizon; `regular_mask` and `sea_labels` (`0` on
      regular cells, `1, 2, ...` by sea, largest first) at the last horizon;
    - `rbar`, `protocol`, `tol`, `min_area`.
    """

    horizons: tuple[int, ...]
    thresholds: tuple[float, ...]
    regular: tuple[float, ...]
    convergence: str
    change: float
    status: str
    seas: tuple[float, ...]
    islands: list[Island]
    fields: list[ftle.FTLEField]
    regular_mask: np.ndarray
    sea_labels: np.ndarray
    rbar: float
    protocol: Protocol
    tol: float
    min_area: float

    def to_dict(self) -> dict:
        """Plain JSON data (fields and masks left out)."""
        return dict(rbar=self.rbar, protocol=self.protocol.to_dict(),
                    horizons=list(self.horizons), thresholds=list(self.thresholds),
                    regular=list(self.regular), convergence=self.convergence,
                    change=self.change, status=self.status, seas=list(self.seas),
                    islands=[i.to_dict() for i in self.islands], tol=self.tol,
                    min_area=self.min_area)


# --------------------------------------------------------------------------------------
# Grid topology (NumPy)
# --------------------------------------------------------------------------------------


def grid_labels(mask) -> tuple[np.ndarray, int]:
    """Connected components of a boolean `(n_y, n_phi)` mask of the `(phi, y)` grid, four
    neighbours, periodic in longitude (columns `0` and `n_phi - 1` are neighbours).

    **Returns:** `(labels, count)`: labels `1 .. count` (`0` off the mask), numbered in
    order of first appearance (row-major), so equal masks give equal labels.
    """
    # lazy: scipy is heavy to import, and only this path needs it
    from scipy import ndimage

    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2-D (n_y, n_phi), got shape {m.shape}")
    lab, n = ndimage.label(m)
    parent = np.arange(n + 1)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b in zip(lab[:, 0], lab[:, -1], strict=True):
        if a and b:
            ra, rb = find(int(a)), find(int(b))
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(i) for i in range(n + 1)])
    lab = roots[lab]
    _, first = np.unique(lab.ravel(), return_index=True)
    order = np.unique(lab.ravel())[np.argsort(first)]
    order = order[order != 0]
    remap = np.zeros(n + 1, dtype=int)
    remap[order] = np.arange(1, len(order) + 1)
    return remap[lab], len(order)


def _cells(points, rbar: float, yc: float, n_phi: int, n_y: int) -> np.ndarray:
    """Flat cell index of each point of the bulk zone on the grid, `-1` in the layer cap."""
    p = np.asarray(points)
    phi = np.arctan2(p[..., 0], p[..., 2])
    j = np.clip(np.floor((phi + np.pi) / (2 * np.pi) * n_phi).astype(int), 0, n_phi - 1)
    i = np.clip(np.floor((p[..., 1] + rbar) / (yc + rbar) * n_y).astype(int), 0, n_y - 1)
    return np.where(p[..., 1] <= yc, i * n_phi + j, -1)


def sea_classes(pieces, n_pieces: int, visits) -> np.ndarray:
    """Join pieces of the chaotic set that trajectories connect.

    **Arguments:** `pieces`: `(m,)` piece label (`1 .. n_pieces`) of each chaotic cell;
    `visits`: `(T, m)` piece label of the cell each of those cells' trajectory is in at each
    sampled time (`0`: a regular cell or the layer cap, ignored).

    **Returns:** `(n_pieces + 1,)` array: the sea (smallest piece label of its class) of
    each piece; entry 0 is 0.
    """
    parent = np.arange(n_pieces + 1)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    src = np.broadcast_to(np.asarray(pieces), np.shape(visits))
    v = np.asarray(visits)
    keep = (v > 0) & (v != src)
    pairs = np.unique(np.stack((src[keep], v[keep]), axis=1), axis=0) if keep.any() else ()
    for a, b in pairs:
        ra, rb = find(int(a)), find(int(b))
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    return np.array([find(i) for i in range(n_pieces + 1)])


def winding_turns(samples, centre, frame) -> np.ndarray:
    """Net turns of trajectories about a point of the shell.

    **Arguments:** `samples` `(T, m, 3)`: `T` successive iterates of `m` points; `centre`
    `(3,)`; `frame` `(3, 2)`: an orthonormal basis of the tangent plane at `centre`
    (`shells.tangent_frame`).

    **Returns:** `(m,)`: the sum of the angle steps about `centre` (each in `(-pi, pi]`)
    over `2 pi`. A trajectory on a closed curve that does not encircle `centre` gives less
    than one turn in absolute value.
    """
    v = (np.asarray(samples) - np.asarray(centre)) @ np.asarray(frame)
    ang = np.arctan2(v[..., 1], v[..., 0])
    d = np.angle(np.exp(1j * np.diff(ang, axis=0)))
    return np.sum(d, axis=0) / (2 * np.pi)


# --------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------


def _check_horizons(horizons) -> tuple[int, ...]:
    h = tuple(model.check_periods(v, 2, "horizons") for v in np.atleast_1d(horizons))
    if len(h) < 2 or any(b <= a for a, b in zip(h, h[1:], strict=False)):
        raise ValueError(f"horizons must be two or more increasing period counts, got {h}")
    return h


def _elliptic(orbits) -> list[periodic_orbits.PeriodicOrbit]:
    out = []
    for o in orbits:
        if not isinstance(o, periodic_orbits.PeriodicOrbit):
            raise ValueError("orbits must be PeriodicOrbit values (periodic_orbits."
                             f"periodic_orbits), got {type(o).__name__}")
        if o.kind == "elliptic":
            out.append(o)
    return out


@guard.interruptible_api  # Ctrl-C ends the compiled call at once
def islands(rbar, protocol: Protocol, horizons: Sequence[int] = (100, 200, 400), *,
            orbits=None, max_period: int = 2, seeds: int = 32, n_phi: int = 120,
            n_y: int = 60, c: float = 2.0, tol: float = 0.02, min_area: float = 0.01,
            min_turns: float = 1.5) -> IslandReport:
    """Regular fraction with its convergence, the island of each elliptic orbit, and the
    barrier status of shell `rbar` (symmetric protocol; method in the module docstring).

    **Arguments:**

    - `rbar`: shell label in `(eps, 1)`; `protocol`: a symmetric `Protocol`.
    - `horizons`: two or more increasing FTLE horizons in periods; the islands and seas
      are measured at each (their trajectories over that horizon), the status at the last.
    - `orbits`: `PeriodicOrbit` values of this shell (only the elliptic ones are used);
      default: `periodic_orbits.periodic_orbits(rbar, protocol, max_period, seeds=seeds)`.
    - `n_phi`, `n_y`: the FTLE grid (`ftle.ftle_field`).
    - `c`: threshold `c log(n) / n` per period at horizon `n`.
    - `tol`: convergence tolerance on the fractions (absolute, of the bulk zone).
    - `min_area`: the smallest sea (fraction of the bulk zone) that counts as a large
      sea; an island of fewer than `max(4, min_area * cells / 4)` cells is `"unresolved"`.
    - `min_turns`: net turns about an orbit point over the horizon that put a regular cell
      in that orbit's island.

    **Returns:** an `IslandReport`.
    """
    eps = _check(rbar, protocol)
    hs = _check_horizons(horizons)
    c = model.check_positive(c, "c")
    tol = model.check_positive(tol, "tol")
    min_area = model.check_positive(min_area, "min_area")
    min_turns = model.check_positive(min_turns, "min_turns")
    if orbits is None:
        orbits = periodic_orbits.periodic_orbits(rbar, protocol, max_period, seeds=seeds)
    ell = _elliptic(orbits)
    rb = float(rbar)
    fields, regular, thresholds = [], [], []
    per_h: list[tuple[np.ndarray, np.ndarray, list[float], list[np.ndarray], list[int]]] = []
    for n in hs:
        f = ftle.ftle_field(rb, protocol, n, n_phi, n_y)
        thr = c * np.log(n) / n
        fields.append(f)
        thresholds.append(float(thr))
        reg = f.ftle < thr
        regular.append(float(reg.mean()))
        per_h.append(_measure(f, reg, ell, rb, eps, protocol, n, min_area, min_turns))
    reg, sea_lab, sea_areas, masks, borders = per_h[-1]
    change = regular[-1] - regular[-2]
    conv = CONVERGENCE[0] if abs(change) <= tol else CONVERGENCE[1]
    min_cells = max(4, int(np.ceil(min_area * reg.size / 4)))
    isl = []
    for k, o in enumerate(ell):
        areas = tuple(float(h[3][k].mean()) for h in per_h)
        if masks[k].sum() < min_cells:
            st = ISLAND_STATUSES[2]
        elif borders[k] >= 2 or not sea_areas:
            st = ISLAND_STATUSES[1]
        else:
            st = ISLAND_STATUSES[0]
        ic = CONVERGENCE[0] if abs(areas[-1] - areas[-2]) <= tol else CONVERGENCE[1]
        isl.append(Island(o, areas[-1], areas, st, ic, int(borders[k]), masks[k]))
    cells = [int(m.sum()) for m in masks]
    isl = [i._replace(shared=tuple(
        j for j in range(len(isl)) if j != k and min(cells[k], cells[j]) > 0
        and (masks[k] & masks[j]).sum() >= 0.5 * min(cells[k], cells[j])))
        for k, i in enumerate(isl)]
    if len(sea_areas) != 1:
        status = STATUSES[1]
    elif any(i.status == ISLAND_STATUSES[0] for i in isl):
        status = STATUSES[0]
    else:
        status = STATUSES[2]
    return IslandReport(hs, tuple(thresholds), tuple(regular), conv, float(change), status,
                        tuple(sea_areas), isl, fields, reg, sea_lab, rb, protocol,
                        float(tol), float(min_area))


def _check(rbar, protocol: Protocol) -> float:
    if not isinstance(protocol, Protocol):
        raise ValueError(f"protocol must be a Protocol, got {type(protocol).__name__}")
    if not protocol.is_symmetric:
        raise ValueError("islands needs a symmetric protocol (eps_z == eps_x): only then is "
                         "each shell invariant")
    eps = float(protocol.eps)
    shells.check_rbar(rbar, eps)
    return eps


def _measure(field, reg, ell, rb, eps, protocol, n, min_area, min_turns):
    """Seas, island masks and the number of large seas each island touches."""
    # lazy: scipy is heavy to import, and only this path needs it
    from scipy import ndimage

    n_y, n_phi = reg.shape
    yc = float(shells.y_c(rb, eps))
    pts = field.points.reshape(-1, 3)
    traj = np.asarray(exact.trajectory(pts, protocol, n))  # (n + 1, cells, 3)
    # seas: chaotic pieces joined by transport
    pieces, npc = grid_labels(~reg)
    flat = pieces.ravel()
    chaotic = np.flatnonzero(flat)
    cells = _cells(traj[1:, chaotic], rb, yc, n_phi, n_y)
    visits = np.where(cells >= 0, flat[np.maximum(cells, 0)], 0)
    root = sea_classes(flat[chaotic], npc, visits)
    sea_of_cell = root[pieces]
    ids, counts = np.unique(sea_of_cell[sea_of_cell > 0], return_counts=True)
    order = np.argsort(-counts, kind="stable")
    ids, counts = ids[order], counts[order]
    large = counts >= min_area * reg.size
    remap = np.zeros(npc + 1, dtype=int)
    remap[ids] = np.arange(1, len(ids) + 1)
    sea_lab = remap[sea_of_cell]
    sea_areas = [float(a) / reg.size for a in counts[large]]
    n_large = int(large.sum())
    # islands: regular cells winding about a point of the orbit
    masks, borders = [], []
    regf = reg.ravel()
    for o in ell:
        m2 = _winding_mask(traj[:, regf], regf, o, eps, min_turns).reshape(reg.shape)
        # the large seas on each side of the island: components of its complement
        # the large seas it touches (8 neighbours, longitude periodic), by at least
        # CONTACT_CELLS cells each
        pad = np.concatenate([m2[:, -1:], m2, m2[:, :1]], axis=1)
        ring = ndimage.binary_dilation(pad, structure=np.ones((3, 3), bool))[:, 1:-1] & ~m2
        touch = np.bincount(sea_lab[ring], minlength=n_large + 1)[1:n_large + 1]
        borders.append(int(np.sum(touch >= CONTACT_CELLS)))
        masks.append(m2)
    return reg, sea_lab, sea_areas, masks, borders


def _winding_mask(traj, regf, orbit, eps, min_turns) -> np.ndarray:
    """Flat mask of the regular cells (`regf`, whose trajectories are `traj` `(T, m, 3)`)
    that wind at least `min_turns` times about a point of `orbit` under `P^k`."""
    k = int(orbit.period)
    m = np.zeros(regf.size, dtype=bool)
    samples = traj[::k]
    idx = np.flatnonzero(regf)
    for q in np.asarray(orbit.points):
        E = np.asarray(shells.tangent_frame(jnp.asarray(q), eps))
        m[idx[np.abs(winding_turns(samples, q, E)) >= min_turns]] = True
    return m


def orbit_islands(field, orbits, protocol: Protocol, threshold: float | None = None,
                  min_turns: float = 1.5) -> list[tuple[float, np.ndarray]]:
    """The island of each orbit on an FTLE field already computed: the cells with FTLE below
    `threshold` (default `2 log(n) / n`, `n = field.periods`) whose `P^k` iterates over `n`
    periods wind at least `min_turns` times about a point of the orbit (the criterion of
    `islands`, without the seas and horizons). The regular cells' trajectories are computed
    once for all the orbits.

    **Arguments:** `field`: an `ftle.FTLEField` (any value with `ftle` `(n_y, n_phi)`,
    `points` `(n_y, n_phi, 3)`, `periods`, `rbar`) of the shell and `protocol`; `orbits`: a
    sequence of `PeriodicOrbit` of that shell. The criterion is meant for elliptic orbits:
    about a hyperbolic point the regular curves that enclose it (outside its separatrix
    loops) wind too, so its "island" is no island.

    **Returns:** per orbit `(fraction, mask)`: the island's fraction of the grid's cells (of
    the bulk zone's area on an equal-area grid) and its `(n_y, n_phi)` mask.
    """
    eps = _check(field.rbar, protocol)
    orbits = list(orbits)
    for orbit in orbits:
        if not isinstance(orbit, periodic_orbits.PeriodicOrbit):
            raise ValueError(f"orbit must be a PeriodicOrbit, got {type(orbit).__name__}")
    n = model.check_periods(field.periods, 1, "field.periods")
    thr = 2.0 * np.log(n) / n if threshold is None else model.check_positive(threshold,
                                                                           "threshold")
    min_turns = model.check_positive(min_turns, "min_turns")
    reg = np.asarray(field.ftle) < thr
    regf = reg.ravel()
    pts = np.asarray(field.points).reshape(-1, 3)[regf]
    traj = np.asarray(exact.trajectory(pts, protocol, n)) if len(pts) and orbits else \
        np.zeros((n + 1, 0, 3))
    out = []
    for orbit in orbits:
        m = _winding_mask(traj, regf, orbit, eps, min_turns).reshape(reg.shape)
        out.append((float(m.mean()), m))
    return out


def orbit_island(field, orbit: periodic_orbits.PeriodicOrbit, protocol: Protocol,
                 threshold: float | None = None, min_turns: float = 1.5
                 ) -> tuple[float, np.ndarray]:
    """The island of one orbit (`orbit_islands` of `[orbit]`).

    **Returns:** `(fraction, mask)`: the island's fraction of the grid's cells (of the bulk
    zone's area on an equal-area grid) and its `(n_y, n_phi)` mask.
    """
    return orbit_islands(field, [orbit], protocol, threshold, min_turns)[0]
