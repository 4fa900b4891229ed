"""The outputs that advance the tracers and keep positions: `[outputs.pattern]` (the final
positions), `[outputs.poincare]` (the stroboscopic iterates of seeds) and
`[outputs.trajectories]` (positions every `every` periods).
"""

from __future__ import annotations

from typing import final

import numpy as np

from tumbler_ode.core import shells
from tumbler_ode.scenes.outputs.base import (
    Output,
    figure_files,
    mem_points,
    save_planned,
    scene_title,
)
from tumbler_ode.scenes.rules import with_output, without
from tumbler_ode.scenes.scene import tracer_points


@final
class Pattern(Output):
    """`[outputs.pattern]`: the mixing pattern after `periods` periods (final positions
    only), optionally the points."""

    name = "pattern"
    deterministic_shell = True

    def plan(self, scene, ctx):
        s = self.spec(scene)
        n_p = scene.tracers["N"] ** 2 * s["M"] ** 2
        return self.make_step(
            f"mixing pattern after {s['periods']} periods ({n_p} tracers, M = {s['M']})",
            ctx.how, n_p, s["periods"], 2 * n_p * s["periods"], "final positions only",
            ctx.integrated, figure_files("pattern", s["formats"])
            + (("pattern.npz",) if s["save_points"] else ()), mem_points(n_p))

    def run(self, step, scene, eng, tmp):
        from tumbler_ode import plotting  # heavy: matplotlib, imported only when a figure is drawn

        s, tr = self.spec(scene), scene.tracers
        rbar, eps = tr["rbar"], scene.eps_z
        pts, gray = shells.seed_tracers(rbar, eps, tr["N"], s["M"])
        final = eng.advance(np.asarray(pts), step.periods)
        fig, left = plotting.pattern_figure(final, np.asarray(gray), rbar, eps,
                                            title=scene_title(scene, "pattern", step.periods))
        save_planned(step, fig, tmp, "pattern")
        if "pattern.npz" in step.files:
            np.savez_compressed(step.path(tmp, "pattern.npz"), points=final,
                                gray=np.asarray(gray))
        return {"tracers": len(final), "left_out": left}


@final
class Poincare(Output):
    """`[outputs.poincare]`: the stroboscopic iterates of seeds on the shell (or of the
    tracers), and their figure; no other tracer is advanced."""

    name = "poincare"

    def check(self, d, g):
        """Not with volume tracers, nor diffusing shell seeds; `seeds` only with shell
        tracers (dropped otherwise: the tracers are the seeds); then `periods` (the base)."""
        self.refuse_volume(d, g)
        kind = d["tracers"]["kind"]
        if kind == "shell" and g.family == "sde":
            g.err("[outputs.poincare]", "diffusing seeds leave the shell, whose section it "
                  f"draws: use [tracers] kind = 'points' or 'grid' with [method] kind = "
                  f"{d['method']['kind']!r}")
        if kind != "shell":
            if "seeds" in g("outputs.poincare"):
                g.err("[outputs.poincare] seeds", "only with shell tracers (with points or "
                      "grid tracers, the tracers are the seeds)")
            d = with_output(d, "poincare", without(d["outputs"]["poincare"], "seeds"))
        return super().check(d, g)

    def plan(self, scene, ctx):
        s = self.spec(scene)
        n_s = s.get("seeds", ctx.n_tracers)
        seeds = f"{n_s} seeds on the shell" if scene.tracers["kind"] == "shell" else \
            f"{n_s} tracers"
        return self.make_step(
            f"Poincare section: {seeds}, {s['periods']} periods", ctx.how, n_s, s["periods"],
            2 * n_s * s["periods"], f"the seeds' iterates ({s['periods'] + 1} x {n_s} x 3); "
            "no other tracer is advanced", ctx.integrated,
            ("poincare.npz",) + figure_files("poincare", s["formats"]),
            mem_points(n_s) + 2 * (s["periods"] + 1) * n_s * 24)

    def run(self, step, scene, eng, tmp):
        from tumbler_ode import plotting  # heavy: matplotlib, imported only when a figure is drawn

        s, tr = self.spec(scene), scene.tracers
        if tr["kind"] == "shell":
            seeds = plotting.poincare_seeds(tr["rbar"], scene.eps_z, s["seeds"])
        else:
            seeds, _ = tracer_points(scene)
        ns, it = eng.trajectory(seeds, step.periods)
        np.savez_compressed(step.path(tmp, "poincare.npz"), periods=ns, iterates=it)
        title = scene_title(scene, f"Poincaré, {len(seeds)} seeds", f"0..{step.periods}")
        if tr["kind"] == "shell":
            fig = plotting.poincare_figure(it, tr["rbar"], scene.eps_z, title=title)
        else:
            fig = plotting.points_poincare_figure(it, title=title)
        save_planned(step, fig, tmp, "poincare")
        return {"seeds": len(seeds), "iterates": int(it.shape[0])}


@final
class Trajectories(Output):
    """`[outputs.trajectories]`: the tracers' positions every `every` periods."""

    name = "trajectories"

    def plan(self, scene, ctx):
        s, n_tr = self.spec(scene), ctx.n_tracers
        k = len(range(0, s["periods"] + 1, s["every"])) + (s["periods"] % s["every"] != 0)
        return self.make_step(
            f"positions of {n_tr} tracers every {s['every']} period(s), 0..{s['periods']}",
            ctx.how, n_tr, s["periods"], 2 * n_tr * s["periods"],
            f"{k} x {n_tr} x 3 positions", ctx.integrated, ("trajectories.npz",),
            mem_points(n_tr) + (s["periods"] + 1 + k) * n_tr * 24)

    def run(self, step, scene, eng, tmp):
        pts, gray = tracer_points(scene)
        ns, traj = eng.trajectory(pts, step.periods, self.spec(scene)["every"])
        extra = {} if gray is None else {"gray": gray}
        np.savez_compressed(step.path(tmp, "trajectories.npz"), periods=ns, points=traj,
                            **extra)
        return {"shape": list(traj.shape)}
