"""`[outputs.ftle]`: the finite-time Lyapunov exponent on an equal-area grid of the shell,
and its regular fraction.
"""

from __future__ import annotations

from typing import final

import numpy as np

from tumbler_ode.analysis import ftle
from tumbler_ode.scenes.outputs.base import Output, figure_files, save_planned, scene_title


@final
class FTLE(Output):
    """`[outputs.ftle]`: the finite-time Lyapunov exponent on an equal-area grid of the
    shell, and its regular fraction (exact map, forward-mode Jacobians)."""

    name = "ftle"
    deterministic_shell = True

    def plan(self, scene, ctx):
        s = self.spec(scene)
        n_f = s["n_phi"] * s["n_y"]
        return self.make_step(
            f"FTLE after {s['periods']} periods on a {s['n_phi']} x {s['n_y']} equal-area "
            f"grid of shell Rbar = {scene.tracers['rbar']:g}, and its regular fraction",
            "exact map, Jacobians by forward-mode autodiff (ftle.ftle_field)", n_f,
            s["periods"], 2 * n_f * s["periods"], "the FTLE field (n_y x n_phi)", False,
            ("ftle.npz",) + figure_files("ftle", s["formats"]), n_f * 8 * 64)

    def run(self, step, scene, eng, tmp):
        from tumbler_ode import plotting  # heavy: matplotlib, imported only when a figure is drawn
        s, n = self.spec(scene), step.periods
        f = ftle.ftle_field(scene.tracers["rbar"], eng.protocol, n, s["n_phi"], s["n_y"])
        thr = s.get("threshold", 2.0 * np.log(n) / n if n > 1 else 0.0)
        regular = float(np.mean(f.ftle < thr))
        np.savez_compressed(step.path(tmp, "ftle.npz"), phi=f.phi, y=f.y, ftle=f.ftle,
                            threshold=thr)
        fig = plotting.ftle_figure(f, title=scene_title(scene, "FTLE", n)
                                   + f"\nregular fraction {regular:.3f} (FTLE < {thr:.3g})")
        save_planned(step, fig, tmp, "ftle")
        return {"regular_fraction": regular, "threshold": thr,
                "ftle_mean": float(np.nanmean(f.ftle)), "ftle_max": float(np.nanmax(f.ftle))}
