"""The dynamics on the shell: `[outputs.orbits]` (the periodic orbits of periods
1..max_period and their stability), `[outputs.branch]` (the continuation of one orbit in a
parameter, with its events) and `[outputs.manifolds]` (the stable and unstable manifolds of
a hyperbolic point, and their homoclinic points); one orbit search shared by the three.
"""

from __future__ import annotations

import json
from typing import final

import numpy as np

from tumbler_ode.analysis import continuation as co
from tumbler_ode.analysis import manifolds as mf
from tumbler_ode.analysis import stability
from tumbler_ode.analysis.periodic_orbits import SEARCH_BATCH
from tumbler_ode.core import exact, model
from tumbler_ode.scenes.outputs.base import (
    Output,
    mem_points,
    save_planned,
    scene_title,
)
from tumbler_ode.scenes.rules import Given
from tumbler_ode.scenes.scene import Scene
from tumbler_ode.scenes.schema import BRANCH_PARAMETERS, SceneError

#: `kind` of `[outputs.branch]` -> the stability classes (`classify_trace`) it takes.


def check_orbit_output(name: str, d: dict, g: Given) -> dict:
    """The rule of the orbit outputs: shell tracers (the orbits live on the invariant
    shell) and the exact map (its Jacobians)."""
    kind = d["tracers"]["kind"]
    if kind != "shell":
        g.err(f"[outputs.{name}]", f"needs shell tracers ([tracers] kind = 'shell': the "
              f"orbits live on the invariant shell Rbar), got {kind!r}")
    if g.family != "exact" or g.pwi:
        g.err(f"[outputs.{name}]", f"needs [method] kind = 'exact' (the orbit search, the "
              f"continuation and the manifolds use the exact map's Jacobians), got "
              f"{d['method']['kind']!r}")
    return d


def _pick_orbit(scene, eng, out: str, kinds, seeds: int):
    """The `index`-th orbit of minimal period `period` with a class in `kinds` (from the
    shared search); a `SceneError` naming the key when there is none."""
    s = scene.outputs[out]
    k, i = s["period"], s["index"]
    orbs, _ = eng.orbit_search(k, seeds)
    match = [o for o in orbs if o.period == k and o.kind in kinds]
    what = "/".join(sorted(set(kinds))) if len(kinds) < 4 else "any"
    if not match:
        raise SceneError(f"{scene.source}: [outputs.{out}] period: no {what} orbit of period "
                         f"{k} found on Rbar = {scene.tracers['rbar']:g} with seeds = {seeds} "
                         "(more seeds, or another period)")
    if i >= len(match):
        raise SceneError(f"{scene.source}: [outputs.{out}] index: {i}, but only {len(match)} "
                         f"{what} orbit(s) of period {k} were found (0 .. {len(match) - 1})")
    return match[i], len(match)


def _user_value(parameter: str, v: float) -> float:
    """A parameter value in the user's units (degrees for the angles)."""
    return float(np.degrees(v)) if parameter.startswith("theta") else float(v)


def _how_rbar(scene: Scene) -> str:
    return f"Rbar = {scene.tracers['rbar']:g}"


@final
class Orbits(Output):
    """`[outputs.orbits]`: the periodic orbits of periods 1..max_period on the shell (one
    search shared with the other orbit outputs), their stability, and their figure."""

    name = "orbits"

    def check(self, d, g):
        """Shell tracers and the exact map (see `check_orbit_output`)."""
        return check_orbit_output(self.name, d, g)
    runs_periods = False   # a search or a continuation, not a run of periods

    def plan(self, scene, ctx):
        s = self.spec(scene)
        k = s["max_period"]
        maps, what = ctx.search(k, s["seeds"], s["iterations"], s["tol"])
        bg = 16 * 300 * 2 if s["plot"] and s["background"] == "poincare" else 0
        return self.make_step(
            f"periodic orbits of period 1..{k} on shell {_how_rbar(scene)}: {what}; per orbit "
            "period, stability, trace, det, rotation number, residual, points",
            "exact map, Jacobians by forward-mode autodiff (periodic_orbits.periodic_orbits)",
            s["seeds"], k, maps + bg, "the orbits found (a few points each)", False,
            ("orbits.json", "orbits.csv") + (("orbits.png",) if s["plot"] else ()),
            mem_points(SEARCH_BATCH * 8) + 2**20)

    def run(self, step, scene, eng, tmp):
        s, tr = self.spec(scene), scene.tracers
        rbar, eps, kmax = tr["rbar"], scene.eps_z, step.periods
        orbs, reused = eng.orbit_search(kmax, s["seeds"], s["iterations"], s["tol"])
        doc = dict(rbar=rbar, eps=eps, theta_z_deg=scene["protocol"]["theta_z_deg"],
                   theta_x_deg=scene["protocol"]["theta_x_deg"], order=scene.order,
                   max_period=kmax, seeds=s["seeds"], iterations=s["iterations"],
                   tol=s["tol"], orbits=[o.to_dict() for o in orbs])
        step.path(tmp, "orbits.json").write_text(json.dumps(doc, indent=1) + "\n")
        with open(step.path(tmp, "orbits.csv"), "w") as fh:
            fh.write("index,period,kind,trace,det,rotation_number,residual,margin,in_layer,"
                     "x,y,z\n")
            for i, o in enumerate(orbs):
                x, y, z = o.points[0]
                rot = "" if np.isnan(o.rotation_number) else f"{o.rotation_number:.12g}"
                fh.write(f"{i},{o.period},{o.kind},{o.trace:.17g},{o.det:.17g},{rot},"
                         f"{o.residual:.3e},{o.margin:.6g},{int(np.sum(o.in_layer))},"
                         f"{x:.17g},{y:.17g},{z:.17g}\n")
        if step.formats("orbits"):
            from tumbler_ode import (
                plotting,  # heavy: matplotlib, imported only when a figure is drawn
            )

            bg = None
            if s["background"] == "poincare":
                seeds = plotting.poincare_seeds(rbar, eps, 16)
                bg = np.asarray(exact.trajectory(np.asarray(seeds), eng.protocol, 300))
            fig = plotting.orbits_figure(
                orbs, rbar, eps, background=bg,
                title=scene_title(scene, f"periodic orbits, periods 1..{kmax}",
                             None).replace(": ", ":\n", 1))
            save_planned(step, fig, tmp, "orbits")
        counts = {str(k): sum(o.period == k for o in orbs) for k in range(1, kmax + 1)}
        return {"orbits": len(orbs), "per_period": counts, "search_reused": reused,
                "max_residual": max((float(o.residual) for o in orbs), default=None),
                "kinds": [str(o.kind) for o in orbs],
                "traces": [float(o.trace) for o in orbs]}


@final
class Branch(Output):
    """`[outputs.branch]`: the pseudo-arclength continuation of a periodic orbit in one
    parameter, with its events (saddle-node, period-doubling, 1:3, 1:4, border
    collisions)."""

    name = "branch"

    def check(self, d, g):
        """Shell tracers and the exact map (see `check_orbit_output`); the `stop` lies in
        its parameter's range (user units: degrees for the angles) and differs from the
        start."""
        d = check_orbit_output(self.name, d, g)
        b = d["outputs"]["branch"]
        eps, rbar = d["tumbler"]["eps_z"], d["tracers"]["rbar"]
        par, stop = b["parameter"], b["stop"]
        start = {"rbar": rbar, "eps": eps, "theta_z_deg": d["protocol"]["theta_z_deg"],
                 "theta_x_deg": d["protocol"]["theta_x_deg"]}[par]
        if par == "rbar" and not eps < stop < 1.0:
            g.err("[outputs.branch] stop", f"for parameter 'rbar' must lie in (eps, 1) = "
                  f"({eps:g}, 1), got {stop!r}")
        if par == "eps" and not 0.0 < stop < rbar:
            g.err("[outputs.branch] stop", f"for parameter 'eps' must lie in (0, rbar) = (0, "
                  f"{rbar:g}), got {stop!r}")
        if par in ("theta_z_deg", "theta_x_deg"):
            hi = float(np.degrees(model.THETA_MAX))
            if not 0.0 <= stop <= hi:
                g.err("[outputs.branch] stop", f"for parameter {par!r} must lie in [0, "
                      f"{hi:g}] degrees, got {stop!r}")
        if stop == start:
            g.err("[outputs.branch] stop", f"equals the start value {start!r} of {par!r}: "
                  "nothing to continue")
        return d
    runs_periods = False   # a search or a continuation, not a run of periods

    def plan(self, scene, ctx):
        s = self.spec(scene)
        k, par = s["period"], s["parameter"]
        maps, what = ctx.search(k, s["seeds"])
        start = {"rbar": scene.tracers["rbar"], "eps": scene.eps_z,
                 "theta_z_deg": scene["protocol"]["theta_z_deg"],
                 "theta_x_deg": scene["protocol"]["theta_x_deg"]}[par]
        span = abs(s["stop"] - start) * (np.pi / 180 if par.startswith("theta") else 1.0)
        n_steps = min(s["max_steps"], int(np.ceil(span / s["step"] * 2)) + 1)
        # per step: <= 12 corrector iterations, each the map of k periods with its Jacobian
        # (~5 map evaluations), plus the stability at every branch point
        return self.make_step(
            f"pseudo-arclength continuation of the {s['kind']} period-{k} orbit #{s['index']} "
            f"in {par} from {start:g} to {s['stop']:g} (events: saddle-node, period-doubling, "
            f"1:3, 1:4, border collisions); start: {what}",
            "exact map, Jacobians by forward-mode autodiff (continuation.continue_orbit)", 1,
            k, maps + n_steps * 13 * 5 * 2 * k, f"the branch (<= {n_steps} points, estimated)",
            False, ("branch.csv",) + (("branch.png",) if s["plot"] else ()), 2**20)

    def run(self, step, scene, eng, tmp):
        s, tr, k = self.spec(scene), scene.tracers, step.periods
        par = s["parameter"]
        lib = BRANCH_PARAMETERS[par]
        o, n_match = _pick_orbit(scene, eng, "branch", stability.ORBIT_KINDS[s["kind"]], s["seeds"])
        stop = float(np.deg2rad(s["stop"])) if lib.startswith("theta") else float(s["stop"])
        try:
            b = co.continue_orbit(o.points[0], tr["rbar"], eng.protocol, k, lib, stop=stop,
                                  step=s["step"], max_steps=s["max_steps"])
        except ValueError as e:
            raise SceneError(f"{scene.source}: [outputs.branch]: {e}") from None
        pv = np.array([_user_value(lib, v) for v in b.values])
        events = [dict(kind=e.kind, value=_user_value(lib, e.value),
                       trace=None if np.isnan(e.trace) else float(e.trace),
                       point=np.asarray(e.point).tolist(), smooth=bool(e.smooth))
                  for e in b.events]
        with open(step.path(tmp, "branch.csv"), "w") as fh:
            for ev in events:
                fh.write(f"# event: {ev['kind']}, {par} = {ev['value']:.10g}, smooth = "
                         f"{ev['smooth']}\n")
            fh.write(f"{par},trace,kind,residual,det,x,y,z\n")
            for i in range(len(pv)):
                fh.write(f"{pv[i]:.17g},{b.trace[i]:.17g},{b.kind[i]},{b.residual[i]:.3e},"
                         f"{b.det[i]:.17g}," + ",".join(f"{v:.17g}" for v in b.points[i])
                         + "\n")
        if step.formats("branch"):
            from tumbler_ode import (
                plotting,  # heavy: matplotlib, imported only when a figure is drawn
            )

            fig = plotting.branch_figure(
                b, pv, k, par, lambda v: _user_value(b.parameter, v),
                title=scene_title(scene, f"period-{k} orbit continued in {par}, start",
                             None).replace(": ", ":\n", 1))
            save_planned(step, fig, tmp, "branch")
        return {"start": o.to_dict(), "matching_orbits": n_match, "points": len(pv),
                "stopped": b.stopped, "parameter": par,
                "range": [float(pv.min()), float(pv.max())],
                "trace_range": [float(b.trace.min()), float(b.trace.max())],
                "kinds": sorted(set(str(v) for v in b.kind)),
                "max_residual": float(np.max(b.residual)), "events": events}


@final
class Manifolds(Output):
    """`[outputs.manifolds]`: the stable and unstable manifolds (both sides) of a
    hyperbolic periodic point, and their homoclinic points."""

    name = "manifolds"

    def check(self, d, g):
        """Shell tracers and the exact map (see `check_orbit_output`)."""
        return check_orbit_output(self.name, d, g)
    runs_periods = False   # a search or a continuation, not a run of periods

    def plan(self, scene, ctx):
        s = self.spec(scene)
        k = s["period"]
        maps, what = ctx.search(k, s["seeds"])
        n_pts = s["arclength"] / s["max_spacing"] * 2.0 * 4   # 4 branches, x2 refinement
        return self.make_step(
            f"stable and unstable manifolds (both sides, arclength {s['arclength']:g}, "
            f"spacing <= {s['max_spacing']:g}) of the hyperbolic period-{k} point "
            f"#{s['index']}, and up to {s['max_homoclinic']} homoclinic points per pair of "
            f"branches; start: {what}",
            "exact map and its exact inverse (manifolds.manifold, "
            "manifolds.homoclinic_points)", int(n_pts), k,
            maps + int(n_pts * 12 * 2 * 2 * k), f"~{int(n_pts)} manifold points", False,
            ("manifolds.npz",) + (("manifolds.png",) if s["plot"] else ()),
            int(n_pts * 3 * 8 * 4) + 2**20)

    def run(self, step, scene, eng, tmp):
        s, tr, k = self.spec(scene), scene.tracers, step.periods
        rbar = tr["rbar"]
        o, n_match = _pick_orbit(scene, eng, "manifolds", stability.ORBIT_KINDS["hyperbolic"],
                                 s["seeds"])
        p0 = o.points[0]
        br = {(kd, sd): mf.manifold(p0, rbar, eng.protocol, k, kd, sd,
                                    arclength=s["arclength"], max_spacing=s["max_spacing"])
              for kd in ("unstable", "stable") for sd in (1, -1)}
        homs = []
        if s["max_homoclinic"]:
            for su in (1, -1):
                for ss in (1, -1):
                    homs += [(su, ss, h) for h in mf.homoclinic_points(
                        br["unstable", su], br["stable", ss], max_points=s["max_homoclinic"])]
        arrays = {}
        for (kd, sd), m in br.items():
            nm = f"{kd}_{'plus' if sd > 0 else 'minus'}"
            arrays[nm], arrays[f"t_{nm}"] = m.points, m.t
        H = np.array([h.point for _, _, h in homs]).reshape(-1, 3)
        np.savez_compressed(step.path(tmp, "manifolds.npz"), point=p0, trace=o.trace,
                            period=k, rbar=rbar, eps=scene.eps_z, homoclinic=H,
                            homoclinic_sides=np.array([(a, b) for a, b, _ in homs])
                            .reshape(-1, 2), **arrays)
        if step.formats("manifolds"):
            from tumbler_ode import (
                plotting,  # heavy: matplotlib, imported only when a figure is drawn
            )

            fig = plotting.manifolds_figure(
                br, o, H, rbar, scene.eps_z,
                title=scene_title(scene, "stable and unstable manifolds", None)
                .replace(": ", ":\n", 1))
            save_planned(step, fig, tmp, "manifolds")
        hp = [dict(unstable_side=su, stable_side=ss, point=h.point.tolist(), t_u=float(h.t_u),
                   t_s=float(h.t_s), gap=float(h.gap), angle=float(h.angle),
                   back_unstable=float(h.backward), back_stable=float(h.forward))
              for su, ss, h in homs]
        return {"point": o.to_dict(), "matching_orbits": n_match,
                "branches": {f"{kd} {sd:+d}": dict(points=len(m.points),
                                                    arclength=float(m.arclength),
                                                    eigenvalue=float(m.eigenvalue),
                                                    max_spacing=float(m.max_spacing),
                                                    unresolved=int(m.unresolved))
                             for (kd, sd), m in br.items()},
                "homoclinic_points": hp}
