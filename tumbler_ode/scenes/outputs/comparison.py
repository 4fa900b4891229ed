"""`[outputs.comparison]`: the exact answer (the exact map, or the rigid rotation without
the flowing layer) against the scene's integrator, after each period.
"""

from __future__ import annotations

import json
from typing import final

import numpy as np

from tumbler_ode.analysis import compare
from tumbler_ode.integrators import rigid
from tumbler_ode.scenes.outputs.base import Output, mem_points, save_planned, scene_title, subset
from tumbler_ode.scenes.scene import tracer_points


@final
class Comparison(Output):
    """`[outputs.comparison]`: the exact answer (the exact map, or the rigid rotation
    without the flowing layer) against the scene's integrator, after each period."""

    name = "comparison"

    def check(self, d, g):
        """Not with the PWI or a diffusion method, and an integrator to compare (not the
        exact map); then `periods` (the base)."""
        self.refuse_pwi(g)
        self.refuse_sde(d, g)
        if g.family == "exact":
            g.err("[outputs.comparison]", "compares the exact answer with an integrator: set "
                  "[method] kind = 'diffrax' or 'scipy'")
        return super().check(d, g)

    def plan(self, scene, ctx):
        s = self.spec(scene)
        n_c = min(ctx.n_tracers, s["max_points"])
        runs = 2 if scene.flowing_layer else 1  # per-rotation + per-period integrations
        ref = "rigid rotation (rotation matrices)" if not scene.flowing_layer else "exact map"
        return self.make_step(
            f"{ref} vs {ctx.how}: errors after each period"
            + (" and of each rotation, crossing counts, cost" if scene.flowing_layer else ""),
            f"{ref} + {ctx.how}", n_c, s["periods"], 2 * n_c * s["periods"] * (1 + runs),
            "errors per rotation/period and point", True,
            ("comparison.json", "comparison.txt") + (("comparison.png",) if s["plot"] else ()),
            mem_points(n_c) + 2 * s["periods"] * n_c * 8 * 4)

    def run(self, step, scene, eng, tmp):
        pts, _ = tracer_points(scene)
        pts = pts[subset(len(pts), self.spec(scene)["max_points"])]
        periods = step.periods
        if scene.flowing_layer:
            c = compare.compare(pts, eng.protocol, periods, method=eng.method)
            summary = c.summary()
            table = compare.format_table(c)
            per_max = summary["period_max"]
        else:  # solid-body rotation: rigid rotation vs integrated bulk field
            p_ex, p_int = pts.copy(), pts.copy()
            per_max, per_med = [], []
            for _ in range(periods):
                p_ex = rigid.period_map(p_ex, eng.protocol, 1)
                p_int = eng.advance(p_int, 1)
                err = np.linalg.norm(p_int - p_ex, axis=-1)
                per_max.append(float(err.max()))
                per_med.append(float(np.median(err)))
            summary = {"period_max": per_max, "period_median": per_med}
            table = "\n".join([f"rigid rotation vs {eng.describe()}, {len(pts)} points",
                               f"{'period':>8} {'max error':>12} {'median error':>13}"]
                              + [f"{n + 1:>8} {a:>12.3e} {b:>13.3e}" for n, (a, b)
                                 in enumerate(zip(per_max, per_med, strict=True))])
        summary = {"points": len(pts), "method": eng.describe(),
                   "max_error": float(np.nanmax(per_max)) if np.isfinite(per_max).any()
                   else float("nan"), **summary}
        step.path(tmp, "comparison.json").write_text(json.dumps(summary, indent=2) + "\n")
        step.path(tmp, "comparison.txt").write_text(table + "\n")
        if step.formats("comparison"):
            from tumbler_ode import (
                plotting,  # heavy: matplotlib, imported only when a figure is drawn
            )

            fig = plotting.comparison_figure(
                per_max, summary["period_median"],
                title=scene_title(scene, "comparison", f"1..{periods}") + f"\n{eng.describe()}")
            save_planned(step, fig, tmp, "comparison")
        return {"max_error": summary["max_error"], "points": len(pts)}
