"""`[outputs.peclet]`: the Péclet sweep, I(n) and its tau-bias fit for each Pe = 1/D of the
scene's diffusion method (in the volume, or in the band of shell tracers).
"""

from __future__ import annotations

from pathlib import Path
from typing import final

from tumbler_ode.analysis import band, mixing
from tumbler_ode.methods import Exact
from tumbler_ode.scenes.outputs.base import Output, Step, mem_points, save_planned, scene_title
from tumbler_ode.scenes.outputs.intensity import volume_curve, volume_floor
from tumbler_ode.scenes.scene import n_tracers


@final
class Peclet(Output):
    """`[outputs.peclet]`: I(n) in the volume and its tau-bias fit for each Pe = 1/D (the
    scene's SDE with D = 1/Pe, the same seed: the same Brownian paths scaled by sqrt(2 D)),
    and at Pe = inf the exact map on the same tracers."""

    name = "peclet"

    def check(self, d, g):
        """A diffusion method; volume tracers or shell tracers (measured in the band); then
        `periods` (the base)."""
        if g.family != "sde":
            g.err("[outputs.peclet]", "needs [method] kind = 'sde' or 'split' (its options, "
                  "seed and [effects] diffusion_where are those of the sweep)")
        kind = d["tracers"]["kind"]
        if kind not in ("volume", "shell"):
            g.err("[outputs.peclet]", f"needs volume tracers ([tracers] kind = 'volume') or "
                  f"shell tracers (kind = 'shell', measured in the band Rbar +- band_width), "
                  f"got {kind!r}")
        return super().check(d, g)

    def plan(self, scene, ctx):
        s, tr, n_tr, m = self.spec(scene), scene.tracers, ctx.n_tracers, ctx.engine.method
        p, k = s["periods"], len(s["pe"]) + bool(s["deterministic"])
        pes = ", ".join(f"{v:g}" for v in s["pe"]) + (" and inf" if s["deterministic"] else "")
        files = ("peclet.csv", "peclet_curves.csv") + (("peclet.png",) if s["plot"] else ())
        if tr["kind"] == "shell":
            return self.make_step(
                f"I(n), n = 0..{p}, of {n_tr} tracers seeded on shell {tr['rbar']:g}, in the "
                f"band of labels {tr['rbar']:g} +- {tr['band_width']:g} ({tr['N']}x{tr['N']} "
                f"bins) for Pe = {pes}, and the tau-bias fit of each",
                f"{m.describe().split(' D=')[0]} in the {m.where}, seed {m.seed}, D = 1/Pe"
                + ("; Pe = inf: exact map" if s["deterministic"] else ""), n_tr, p,
                2 * n_tr * p * k,
                f"{k} curves I(n); the positions of the current period only", True, files,
                mem_points(n_tr) + k * (p + 1) * 40)
        return self.make_step(
            f"I(n), n = 0..{p}, in the volume ({tr['K']} x {tr['N']} x {tr['N']} bins) for "
            f"Pe = {pes}, and the tau-bias fit of each",
            f"{m.describe().split(' D=')[0]} seed={m.seed}, D = 1/Pe in the {m.where}"
            + ("; Pe = inf: exact map" if s["deterministic"] else ""), n_tr, p,
            2 * n_tr * p * k, f"{k} curves I(n); the trajectory of one Pe at a time "
            f"({p + 1} x {n_tr} x 3)", True,
            ("peclet.csv", "peclet_curves.csv") + (("peclet.png",) if s["plot"] else ()),
            mem_points(n_tr) + (p + 1) * n_tr * 24 + k * (p + 1) * 16)

    def run(self, step, scene, eng, tmp):
        from tumbler_ode.effects import (
            diffusion,  # lazy: a deterministic scene never imports the SDE module
        )

        s, m, p = self.spec(scene), eng.method, step.periods
        if scene.tracers["kind"] == "shell":
            return self._run_band(step, scene, eng, tmp)
        runs = [(float(pe), m.with_diffusion(diffusion.diffusivity(pe))) for pe in s["pe"]]
        if s["deterministic"]:
            runs.append((float("inf"), Exact()))
        rows, curves = [], []
        for pe, method in runs:
            I, left = volume_curve(scene, eng, method, p)
            f = mixing.fit_tau_bias(I)
            curves.append(I)
            D = method.D if method.diffuses else 0.0
            rows.append({"Pe": pe, "D": D, "tau": float(f.tau), "bias": float(f.bias),
                         "r2": float(f.r2), "rmse": float(f.rmse), "status": str(f.status),
                         "I_last": float(I[-1]), "left_out_max": int(left.max())})
        _write_peclet(step, tmp, rows, curves)
        if step.formats("peclet"):
            from tumbler_ode import (
                plotting,  # heavy: matplotlib, imported only when a figure is drawn
            )

            fig = plotting.peclet_figure(
                rows, curves, volume_floor(scene.tracers),
                label=f"diffusion in the {m.where} ({m.describe().split(' D=')[0]})",
                title=scene_title(scene, f"Péclet sweep, {n_tracers(scene)} tracers", f"0..{p}"))
            save_planned(step, fig, tmp, "peclet")
        return {"rows": rows}


    def _run_band(self, step, scene, eng, tmp):
        """The sweep of shell tracers in the band `Rbar +- band_width`
        (`band.peclet_sweep`, the function of the API and the CLI: the same numbers)."""
        s, tr, m, p = self.spec(scene), scene.tracers, eng.method, step.periods
        sw = band.peclet_sweep(tr["rbar"], eng.protocol, p, s["pe"], method=m,
                               width=tr["band_width"], N=tr["N"], M=tr["M"],
                               deterministic=s["deterministic"],
                               # a bar per curve on a terminal, lines in a log (long runs)
                               progress=True)
        rows = sw.rows()
        _write_peclet(step, tmp, rows, list(sw.I))
        if step.formats("peclet"):
            from tumbler_ode import (
                plotting,  # heavy: matplotlib, imported only when a figure is drawn
            )

            fig = plotting.peclet_figure(
                rows, list(sw.I), 1.0 / tr["M"] ** 2, label=m.describe().split(" D=")[0],
                measure=f"band {tr['rbar']:g} $\\pm$ {tr['band_width']:g}",
                title=scene_title(scene, f"Péclet sweep, {n_tracers(scene)} tracers", f"0..{p}"))
            save_planned(step, fig, tmp, "peclet")
        return {"rows": rows}


def _write_peclet(step: Step, tmp: Path, rows: list, curves: list) -> None:
    """`peclet.csv` and `peclet_curves.csv` (`band.write_sweep`)."""
    band.write_sweep(rows, curves, step.path(tmp, "peclet.csv"),
                     step.path(tmp, "peclet_curves.csv"))
