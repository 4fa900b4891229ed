"""The engine of a scene: its `Protocol` and `Method` (through the registry) and the
`Engine` that advances the scene's points with them.
"""

from __future__ import annotations

import numpy as np

from tumbler_ode.analysis import periodic_orbits as po
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.methods import Method, method_from_table
from tumbler_ode.scenes.scene import Scene

# --------------------------------------------------------------------------------------
# The engine: how the scene's points are advanced
# --------------------------------------------------------------------------------------

#: Layer depth put in the `Protocol` of a scene with no flowing layer (solid-body rotation:
#: the rigid method never reads it).
_RIGID_EPS = 0.5


def scene_protocol(scene: Scene) -> Protocol:
    """The scene's `Protocol` (angles converted from degrees once, by
    `Protocol.from_degrees`; a scene with no flowing layer, or with the zero-thickness limit
    (`[method] kind = "pwi"`), gets placeholder layer depths, which the rigid method and the
    PWI do not read)."""
    p = scene.data["protocol"]
    # no depths: solid-body rotation, or the zero-thickness limit (the PWI ignores them)
    ez = _RIGID_EPS if scene.eps_z is None else scene.eps_z
    ex = _RIGID_EPS if scene.eps_x is None else scene.eps_x
    return Protocol.from_degrees(ez, ex, p["theta_z_deg"], p["theta_x_deg"], scene.order)


def scene_method(scene: Scene) -> Method:
    """The scene's `[method]` table as a `Method` (through the registry:
    `methods.method_from_table`, with the `[effects]` table for the SDE's diffusion); with
    `flowing_layer = false`, solid-body rotation."""
    return method_from_table(scene.method, scene.flowing_layer, scene.data["effects"])


class Engine:
    """Advances points with the scene's method and protocol; counts the work it does
    (`maps`: single-rotation maps of one point)."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.method = scene_method(scene)
        self.protocol = scene_protocol(scene)
        self.maps = 0
        self._orbit_searches: dict = {}

    def orbit_search(self, max_period: int, seeds: int, iterations: int = 30,
                     tol: float = 1e-12) -> tuple[list, bool]:
        """The periodic orbits of period `1..max_period` on the scene's shell
        (`periodic_orbits.periodic_orbits`), shared between the orbit outputs: a search
        with the same `seeds`, `iterations`, `tol` and a period range that covers
        `max_period` is reused (the search of each period is independent of the others, so
        its orbits are those of a search up to `max_period`). The runners count the maps
        of their planned step (which holds the search's maps where the plan runs it).

        **Returns:** `(orbits, reused)`."""
        key = (int(seeds), int(iterations), float(tol))
        if key in self._orbit_searches and self._orbit_searches[key][0] >= max_period:
            return [o for o in self._orbit_searches[key][1] if o.period <= max_period], True
        orbs = po.periodic_orbits(self.scene.tracers["rbar"], self.protocol, int(max_period),
                                  seeds=int(seeds), iterations=int(iterations), tol=tol)
        self._orbit_searches[key] = (int(max_period), orbs)
        return orbs, False

    @property
    def exact(self) -> bool:
        """Whether the scene runs the closed-form map with the flowing layer."""
        return self.method.is_exact_map

    def advance(self, points, periods: int, first_period: int = 0) -> np.ndarray:
        """The points after `periods` periods (only the final positions are kept);
        `first_period`: the index of the first of them (a stochastic method's random
        numbers are keyed by it, so that a run streamed period by period draws the numbers
        of one call; the deterministic methods ignore it). `RuntimeError` if the method
        failed for any point."""
        p = np.asarray(points, dtype=np.float64)
        self.maps += 2 * int(periods) * (p.size // 3)
        if periods == 0:
            return p.copy()
        r = self.method.period_map(p, self.protocol, int(periods),
                                   first_period=int(first_period))
        return r.raise_on_failure(self.method.describe()).points

    def trajectory(self, points, periods: int, every: int = 1):
        """Stroboscopic positions after periods `0, every, 2*every, ..., periods`.

        **Returns:** `(ns, positions)`: the period numbers and an array `(K, n, 3)`.
        """
        p = np.asarray(points, dtype=np.float64)
        ns = list(range(0, periods + 1, every))
        if ns[-1] != periods:
            ns.append(periods)
        m = self.method
        if m.one_call_trajectory and (every == 1 or not m.is_exact_map):
            # one call over all periods (one compilation), then every `every`-th period (a
            # stochastic method's numbers are those of period_map over the same periods);
            # the exact map's sparse trajectory goes block by block (only the kept periods)
            self.maps += 2 * periods * (p.size // 3)
            full = m.trajectory(p, self.protocol, periods).raise_on_failure(m.describe())
            return np.asarray(ns), np.asarray(full.points)[ns]
        out = [p]
        for a, b in zip(ns[:-1], ns[1:], strict=True):
            out.append(self.advance(out[-1], b - a, first_period=a))
        return np.asarray(ns), np.stack(out)

    def describe(self) -> str:
        """The method in a scene's summaries and titles, and the order if x-first."""
        what = self.method.summary or self.method.describe()
        return what + ("" if self.protocol.order == "zx" else ", x-rotation first")
