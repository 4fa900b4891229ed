"""The plan of a scene: its `Protocol` and `Method` (through the registry), the engine that
advances points, and the `Step`s (`plan_scene`, `format_plan`, `estimate_plan`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from tumbler_ode import guard
from tumbler_ode.core import exact
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators.methods import PWI, SDE, Exact, Method, method_from_table
from tumbler_ode.scenes.parse import Scene, _n_tracers  # noqa: F401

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


class _Engine:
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
        from tumbler_ode.analysis import periodic_orbits as po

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
        return isinstance(self.method, Exact)

    def advance(self, points, periods: int, first_period: int = 0) -> np.ndarray:
        """The points after `periods` periods (only the final positions are kept);
        `first_period`: the index of the first of them (the SDE's Brownian paths are keyed
        by it, so that a run streamed period by period draws the paths of one call; the
        deterministic methods do not depend on it). `RuntimeError` if the method failed for
        any point."""
        p = np.asarray(points, dtype=np.float64)
        self.maps += 2 * int(periods) * (p.size // 3)
        if periods == 0:
            return p.copy()
        kw = {"first_period": int(first_period)} if isinstance(self.method, SDE) else {}
        r = self.method.period_map(p, self.protocol, int(periods), **kw)
        return r.raise_on_failure(self.method.describe()).points

    def trajectory(self, points, periods: int, every: int = 1):
        """Stroboscopic positions after periods `0, every, 2*every, ..., periods`.

        **Returns:** `(ns, positions)`: the period numbers and an array `(K, n, 3)`.
        """
        p = np.asarray(points, dtype=np.float64)
        ns = list(range(0, periods + 1, every))
        if ns[-1] != periods:
            ns.append(periods)
        if every == 1 and self.exact:
            self.maps += 2 * periods * (p.size // 3)
            return np.asarray(ns), np.asarray(exact.trajectory(p, self.protocol, periods))
        if isinstance(self.method, SDE | PWI):
            # one call over all periods (one compilation), then every `every`-th period;
            # the SDE's paths are those of period_map over the same periods
            self.maps += 2 * periods * (p.size // 3)
            if isinstance(self.method, SDE):
                full = self.method.trajectory(p, self.protocol, periods)
            else:
                from tumbler_ode.integrators import pwi

                full = pwi.trajectory(p, self.protocol, periods)
            return np.asarray(ns), np.asarray(full)[ns]
        out = [p]
        for a, b in zip(ns[:-1], ns[1:], strict=True):
            out.append(self.advance(out[-1], b - a, first_period=a))
        return np.asarray(ns), np.stack(out)

    def describe(self) -> str:
        if isinstance(self.method, PWI):
            what = "pwi (cut and shuffle, eps -> 0)"
        else:
            what = "exact map" if isinstance(self.method, Exact) else self.method.describe()
        return what + ("" if self.protocol.order == "zx" else ", x-rotation first")


# --------------------------------------------------------------------------------------
# Planner
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Step:
    """One step of a plan: what it computes, why, at what cost, and what it keeps.

    - `name`: the output it produces (`"intensity"`, `"pattern"`, ...);
    - `computes`, `why`: one line each;
    - `method`: how points are advanced (`"exact map"`, `"diffrax tsit5 ..."`, ...);
    - `points`, `periods`: points advanced and periods;
    - `maps`: single-rotation maps of one point (the cost; a comparison counts both
      methods);
    - `stores`: what is kept in memory;
    - `integrator`: whether the step runs a numerical integrator;
    - `files`: the files it writes;
    - `memory`: bytes of the step's largest buffers (an upper estimate: positions with the
      temporaries of the map, kept trajectories, curves).
    """

    name: str
    computes: str
    why: str
    method: str
    points: int
    periods: int
    maps: int
    stores: str
    integrator: bool
    files: tuple[str, ...]
    memory: int = 0

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _mem_points(n: int) -> int:
    """Bytes of `n` positions with the temporaries of a batched map (~8 copies)."""
    return int(n) * 3 * 8 * 8


#: Rows of the fixed search batch of `periodic_orbits.periodic_orbits` (`SEARCH_BATCH`).
_SEARCH_BATCH = 1024


def search_maps(seeds: int, iterations: int, periods) -> int:
    """Single-rotation maps of the orbit search (an estimate): for each period `k`, the
    padded batch of `seeds x 8` SD matrices `x 2` betas runs `iterations` Davidchack-Lai
    steps and ~40 Newton steps, each a map of `k` periods (2 rotations) with its
    forward-mode Jacobian (~4 map evaluations)."""
    rows = -(-int(seeds) * 16 // _SEARCH_BATCH) * _SEARCH_BATCH
    return int(sum(rows * (int(iterations) + 40) * 4 * 2 * k for k in periods))


def _orbit_steps(scene: Scene, how_rbar: str) -> list[Step]:  # noqa: C901
    """The steps of `[outputs.orbits]`, `[outputs.branch]`, `[outputs.manifolds]` (exact
    map, shell tracers, symmetric protocol: the parser's rules)."""
    o, steps = scene.outputs, []
    searched: dict = {}   # (seeds, iterations, tol) -> largest period searched so far

    def search(k, seeds, iterations=30, tol=1e-12):
        key = (seeds, iterations, tol)
        if searched.get(key, 0) >= k:
            return 0, "the orbit search of an earlier step (reused)"
        searched[key] = k
        return search_maps(seeds, iterations, range(1, k + 1)), (
            f"an orbit search of periods 1..{k} ({seeds} seeds x 8 SD matrices x 2 betas, "
            f"{iterations} Davidchack-Lai + Newton steps)")

    if "orbits" in o:
        s = o["orbits"]
        k = s["max_period"]
        maps, what = search(k, s["seeds"], s["iterations"], s["tol"])
        bg = 16 * 300 * 2 if s["plot"] and s["background"] == "poincare" else 0
        steps.append(Step(
            "orbits", f"periodic orbits of period 1..{k} on shell {how_rbar}: {what}; per "
            "orbit period, stability, trace, det, rotation number, residual, points",
            "[outputs.orbits]", "exact map, Jacobians by forward-mode autodiff "
            "(periodic_orbits.periodic_orbits)", s["seeds"], k, maps + bg,
            "the orbits found (a few points each)", False,
            ("orbits.json", "orbits.csv") + (("orbits.png",) if s["plot"] else ()),
            _mem_points(_SEARCH_BATCH * 8) + 2**20))
    if "branch" in o:
        s = o["branch"]
        k, par = s["period"], s["parameter"]
        maps, what = search(k, s["seeds"])
        start = {"rbar": scene.tracers["rbar"], "eps": scene.eps_z,
                 "theta_z_deg": scene["protocol"]["theta_z_deg"],
                 "theta_x_deg": scene["protocol"]["theta_x_deg"]}[par]
        span = abs(s["stop"] - start) * (np.pi / 180 if par.startswith("theta") else 1.0)
        n_steps = min(s["max_steps"], int(np.ceil(span / s["step"] * 2)) + 1)
        # per step: <= 12 corrector iterations, each the map of k periods with its Jacobian
        # (~5 map evaluations), plus the stability at every branch point
        steps.append(Step(
            "branch", f"pseudo-arclength continuation of the {s['kind']} period-{k} orbit "
            f"#{s['index']} in {par} from {start:g} to {s['stop']:g} (events: saddle-node, "
            f"period-doubling, 1:3, 1:4, border collisions); start: {what}",
            "[outputs.branch]", "exact map, Jacobians by forward-mode autodiff "
            "(continuation.continue_orbit)", 1, k, maps + n_steps * 13 * 5 * 2 * k,
            f"the branch (<= {n_steps} points, estimated)", False,
            ("branch.csv",) + (("branch.png",) if s["plot"] else ()), 2**20))
    if "manifolds" in o:
        s = o["manifolds"]
        k = s["period"]
        maps, what = search(k, s["seeds"])
        n_pts = s["arclength"] / s["max_spacing"] * 2.0 * 4   # 4 branches, x2 refinement
        steps.append(Step(
            "manifolds", f"stable and unstable manifolds (both sides, arclength "
            f"{s['arclength']:g}, spacing <= {s['max_spacing']:g}) of the hyperbolic "
            f"period-{k} point #{s['index']}, and up to {s['max_homoclinic']} homoclinic "
            f"points per pair of branches; start: {what}",
            "[outputs.manifolds]", "exact map and its exact inverse "
            "(manifolds.manifold, manifolds.homoclinic_points)", int(n_pts), k,
            maps + int(n_pts * 12 * 2 * 2 * k), f"~{int(n_pts)} manifold points", False,
            ("manifolds.npz",) + (("manifolds.png",) if s["plot"] else ()),
            int(n_pts * 3 * 8 * 4) + 2**20))
    return steps


def plan_scene(scene: Scene) -> list[Step]:
    """The steps that compute the scene's outputs, and only those (see `Step`)."""
    eng = _Engine(scene)
    how = eng.describe()
    integ = eng.method.integrated
    tr = scene.tracers
    n_tr = _n_tracers(scene)
    steps = []
    o = scene.outputs
    if "intensity" in o and tr["kind"] == "volume":
        s = o["intensity"]
        p, K, N, M, Mr = s["periods"], tr["K"], tr["N"], tr["M"], tr["Mr"]
        files = ("intensity.csv",) + (("intensity_fit.json",) if s["fit"] else ()) + (
            ("intensity.png",) if s["plot"] else ())
        sde = isinstance(eng.method, SDE)
        steps.append(Step(
            "intensity", f"I(n), n = 0..{p}, in the volume ({K} x {N} x {N} equal-volume "
            f"bins, {Mr} x {M} x {M} tracers per bin)"
            + (" and its tau-bias fit" if s["fit"] else ""),
            "[outputs.intensity]", how, n_tr, p, 2 * n_tr * p,
            (f"the trajectory ({p + 1} x {n_tr} x 3), then I(n) and the left-out count" if sde
             else "I(n) and the left-out count per period (streamed, no trajectory)"),
            integ, files,
            _mem_points(n_tr) + (p + 1) * (n_tr * 24 + 16 if sde else 16)))
    elif "intensity" in o:
        s = o["intensity"]
        p, N, M = s["periods"], tr["N"], tr["M"]
        files = ("intensity.csv",) + (("intensity_fit.json",) if s["fit"] else ()) + (
            ("intensity.png",) if s["plot"] else ())
        steps.append(Step(
            "intensity", f"I(n), n = 0..{p}, on shell Rbar = {tr['rbar']:g} ({N}x{N} bins, "
            f"{M}x{M} tracers per bin)" + (" and its tau-bias fit" if s["fit"] else ""),
            "[outputs.intensity]", how, n_tr, p, 2 * n_tr * p,
            "I(n) and the left-out count per period; positions of the current period only "
            "(streamed, no trajectory)", integ, files,
            _mem_points(n_tr) + (p + 1) * (16 if eng.exact else 80)))
    if "pattern" in o:
        s = o["pattern"]
        n_p = tr["N"] ** 2 * s["M"] ** 2
        steps.append(Step(
            "pattern", f"mixing pattern after {s['periods']} periods ({n_p} tracers, "
            f"M = {s['M']})", "[outputs.pattern]", how, n_p, s["periods"],
            2 * n_p * s["periods"], "final positions only",
            integ, tuple(f"pattern.{f}" for f in s["formats"])
            + (("pattern.npz",) if s["save_points"] else ()), _mem_points(n_p)))
    if "poincare" in o:
        s = o["poincare"]
        n_s = s.get("seeds", n_tr)
        seeds = f"{n_s} seeds on the shell" if tr["kind"] == "shell" else f"{n_s} tracers"
        steps.append(Step(
            "poincare", f"Poincare section: {seeds}, {s['periods']} periods",
            "[outputs.poincare]", how, n_s, s["periods"], 2 * n_s * s["periods"],
            f"the seeds' iterates ({s['periods'] + 1} x {n_s} x 3); no other tracer is "
            "advanced", integ, ("poincare.npz",) + tuple(f"poincare.{f}" for f in s["formats"]),
            _mem_points(n_s) + 2 * (s["periods"] + 1) * n_s * 24))
    if "trajectories" in o:
        s = o["trajectories"]
        k = len(range(0, s["periods"] + 1, s["every"])) + (s["periods"] % s["every"] != 0)
        steps.append(Step(
            "trajectories", f"positions of {n_tr} tracers every {s['every']} period(s), "
            f"0..{s['periods']}", "[outputs.trajectories]", how, n_tr, s["periods"],
            2 * n_tr * s["periods"], f"{k} x {n_tr} x 3 positions", integ,
            ("trajectories.npz",), _mem_points(n_tr) + (s["periods"] + 1 + k) * n_tr * 24))
    if "ftle" in o:
        s = o["ftle"]
        n_f = s["n_phi"] * s["n_y"]
        steps.append(Step(
            "ftle", f"FTLE after {s['periods']} periods on a {s['n_phi']} x {s['n_y']} "
            f"equal-area grid of shell Rbar = {tr['rbar']:g}, and its regular fraction",
            "[outputs.ftle]", "exact map, Jacobians by forward-mode autodiff "
            "(dynamics.ftle_field)", n_f, s["periods"], 2 * n_f * s["periods"],
            "the FTLE field (n_y x n_phi)", False,
            ("ftle.npz",) + tuple(f"ftle.{f}" for f in s["formats"]), n_f * 8 * 64))
    if "comparison" in o:
        s = o["comparison"]
        n_c = min(n_tr, s["max_points"])
        runs = 2 if scene.flowing_layer else 1  # per-rotation + per-period integrations
        ref = "rigid rotation (rotation matrices)" if not scene.flowing_layer else "exact map"
        steps.append(Step(
            "comparison", f"{ref} vs {how}: errors after each period"
            + (" and of each rotation, crossing counts, cost" if scene.flowing_layer else ""),
            "[outputs.comparison]", f"{ref} + {how}", n_c, s["periods"],
            2 * n_c * s["periods"] * (1 + runs), "errors per rotation/period and point", True,
            ("comparison.json", "comparison.txt") + (("comparison.png",) if s["plot"] else ()),
            _mem_points(n_c) + 2 * s["periods"] * n_c * 8 * 4))
    if "peclet" in o:
        s = o["peclet"]
        p, k = s["periods"], len(s["pe"]) + bool(s["deterministic"])
        pes = ", ".join(f"{v:g}" for v in s["pe"]) + (" and inf" if s["deterministic"] else "")
        steps.append(Step(
            "peclet", f"I(n), n = 0..{p}, in the volume ({tr['K']} x {tr['N']} x {tr['N']} "
            f"bins) for Pe = {pes}, and the tau-bias fit of each",
            "[outputs.peclet]", f"sde {eng.method.solver} dt={eng.method.dt:g} "
            f"seed={eng.method.seed}, D = 1/Pe in the {eng.method.where}"
            + ("; Pe = inf: exact map" if s["deterministic"] else ""), n_tr, p,
            2 * n_tr * p * k, f"{k} curves I(n); the trajectory of one Pe at a time "
            f"({p + 1} x {n_tr} x 3)", True,
            ("peclet.csv", "peclet_curves.csv") + (("peclet.png",) if s["plot"] else ()),
            _mem_points(n_tr) + (p + 1) * n_tr * 24 + k * (p + 1) * 16))
    if "exceptional_set" in o:
        s = o["exceptional_set"]
        ns, ds = s["periods"], s["thickness"]
        nf = s.get("figure_periods") or min(40, max(ns))
        per = int(2 * np.pi * s["rbar"] / (min(ds) / 4)) + 4   # line samples per period
        steps.append(Step(
            "exceptional_set", f"cutting lines E_N of the PWI on the shell R = "
            f"{s['rbar']:g}, coverage Phi for N in {ns} and d in {ds} ({s['samples']} Monte "
            f"Carlo points), line density Phi/d; E_{nf} on the Lambert disk",
            "[outputs.exceptional_set]", "pwi (cut and shuffle, eps -> 0)", s["samples"],
            # maps: every rotation moves every line cut before it (~per N^2 in all)
            max(ns), per * max(ns) ** 2 + int(2 * np.pi / 1.5e-3 + 4) * nf ** 2,
            f"line samples of E_N ({per} per period, {per * max(ns)} in all)",
            False, ("exceptional_set.csv", "exceptional_set.json")
            + tuple(f"exceptional_set.{f}" for f in s["formats"]),
            (per * max(ns) + s["samples"]) * 24 * 4))
    if any(k in o for k in ("orbits", "branch", "manifolds")):
        steps += _orbit_steps(scene, f"Rbar = {tr['rbar']:g}")
    return steps


def format_plan(scene: Scene, steps: Sequence[Step]) -> str:
    """The plan as text (what `tumbler-ode run --dry-run` prints)."""
    s = scene
    head = (f"scene {s.name!r} ({s.source}): theta_z = {s['protocol']['theta_z_deg']:g} deg, "
            f"theta_x = {s['protocol']['theta_x_deg']:g} deg, ")
    if s.flowing_layer and s.eps_z is None:
        head += "zero-thickness layer (eps -> 0: cutting and shuffling)"
    elif s.flowing_layer:
        head += (f"eps = {s.eps_z:g}" if s.symmetric else
                 f"eps_z = {s.eps_z:g}, eps_x = {s.eps_x:g}")
    else:
        head += "no flowing layer (solid-body rotation)"
    lines = [head, f"plan: {len(steps)} step(s)"]
    for i, st in enumerate(steps, 1):
        lines += [
            f"  {i}. {st.name}: {st.computes}",
            f"     method: {st.method}; {st.points} points x {st.periods} periods = "
            f"{st.maps:.3g} maps" + ("; integrator" if st.integrator else ""),
            f"     keeps: {st.stores} (~{guard.format_bytes(st.memory)})",
            f"     writes: {', '.join(st.files)}",
        ]
    total = sum(st.maps for st in steps)
    uses = any(st.integrator for st in steps)
    lines.append(f"total: {total:.3g} single-rotation maps; "
                 + ("an integrator is used" if uses else "no integrator is built")
                 + "; then manifest.json")
    lines.append(estimate_plan(scene, steps).text())
    return "\n".join(lines)


def estimate_plan(scene: Scene, steps: Sequence[Step]):
    """The cost of a plan (`guard.Estimate`): its maps, the largest step's buffers (steps
    run one after another) and the time at the stated rate of the scene's method."""
    from tumbler_ode import guard

    kind = scene.method["kind"]
    if isinstance(scene_method(scene), SDE) and kind not in guard.RATES:
        # no stated SDE rate yet: diffrax's (bench_diffusion.json measures ~2e3 maps/s for
        # heun at dt 0.01, the same order as diffrax's stated 4e3)
        kind = "diffrax"
    big = max(steps, key=lambda st: st.memory) if steps else None
    return guard.Estimate(maps=float(sum(st.maps for st in steps)),
                          memory=float(big.memory if big else 0),
                          method=kind if kind in guard.RATES else "exact",
                          what=f"step {big.name}: {big.stores}" if big else "")
