"""`[outputs.exceptional_set]`: the cutting lines E_N of the zero-thickness limit (the PWI),
their coverage and line density.
"""

from __future__ import annotations

import json
from typing import final

import numpy as np

from tumbler_ode.integrators import pwi
from tumbler_ode.scenes.outputs.base import Output, figure_files, save_planned, scene_title
from tumbler_ode.scenes.rules import with_output


@final
class ExceptionalSet(Output):
    """`[outputs.exceptional_set]`: the cutting lines E_N of the PWI, their coverage
    Phi(N, d) with its Monte Carlo error, the line density Phi/d, and E_N on the Lambert
    disk."""

    name = "exceptional_set"

    def check(self, d, g):
        """The PWI; the iteration counts `periods`: whole numbers >= 1 (default
        `[protocol] periods`), sorted, without repeats."""
        if not g.pwi:
            g.err("[outputs.exceptional_set]", "needs [method] kind = 'pwi' (the cutting "
                  "lines of the zero-thickness limit)")
        spec = d["outputs"]["exceptional_set"]
        ns = spec.get("periods", [float(d["protocol"]["periods"])])
        for v in ns:
            if v != int(v) or v < 1:
                src = "here" if "periods" in g("outputs.exceptional_set") else \
                    "[protocol] periods"
                g.err("[outputs.exceptional_set] periods", f"expected whole numbers >= 1, got "
                      f"{v:g} (from {src})")
        return with_output(d, "exceptional_set", {**spec, "periods": sorted({int(v) for v in ns})})
    runs_periods = False   # its `periods` are iteration counts, checked here

    def plan(self, scene, ctx):
        s = self.spec(scene)
        ns, ds = s["periods"], s["thickness"]
        nf = s.get("figure_periods") or min(40, max(ns))
        per = int(2 * np.pi * s["rbar"] / (min(ds) / 4)) + 4   # line samples per period
        return self.make_step(
            f"cutting lines E_N of the PWI on the shell R = {s['rbar']:g}, coverage Phi for "
            f"N in {ns} and d in {ds} ({s['samples']} Monte Carlo points), line density "
            f"Phi/d; E_{nf} on the Lambert disk",
            "pwi (cut and shuffle, eps -> 0)", s["samples"],
            # maps: every rotation moves every line cut before it (~per N^2 in all)
            max(ns), per * max(ns) ** 2 + int(2 * np.pi / 1.5e-3 + 4) * nf ** 2,
            f"line samples of E_N ({per} per period, {per * max(ns)} in all)", False,
            ("exceptional_set.csv", "exceptional_set.json")
            + figure_files("exceptional_set", s["formats"]),
            (per * max(ns) + s["samples"]) * 24 * 4)

    def run(self, step, scene, eng, tmp):
        from tumbler_ode import plotting  # heavy: matplotlib, imported only when a figure is drawn
        s = self.spec(scene)
        ns, ds, R = list(s["periods"]), [float(d) for d in s["thickness"]], s["rbar"]
        lines = pwi.cutting_lines(eng.protocol, max(ns), rbar=R, spacing=min(ds) / 4)
        c = pwi.coverage(eng.protocol, ns, ds, rbar=R, samples=s["samples"])
        np.savetxt(step.path(tmp, "exceptional_set.csv"),
                   np.column_stack([np.repeat(c.periods, len(ds)),
                                    np.tile(c.thickness, len(ns)), c.phi.ravel(),
                                    c.se.ravel(), (c.phi / c.thickness[None, :]).ravel()]),
                   delimiter=",", header="N,d,phi,se,line_density", comments="",
                   fmt=["%d", "%.10g", "%.10g", "%.10g", "%.10g"])
        density = (c.phi / c.thickness[None, :]).tolist()
        step.path(tmp, "exceptional_set.json").write_text(json.dumps(dict(
            periods=ns, thickness=ds, phi=c.phi.tolist(), se=c.se.tolist(),
            err=c.err.tolist(), method=c.method,
            line_density=density, samples=int(c.samples), rbar=R,
            line_samples=int(len(lines.points)), spacing=float(lines.spacing)), indent=1)
            + "\n")
        nf = s.get("figure_periods") or min(40, max(ns))
        fl = pwi.cutting_lines(eng.protocol, nf, rbar=R, spacing=min(1.5e-3 * R, 0.5 * R))
        fig = plotting.exceptional_set_figure(
            fl, c, title=scene_title(scene, "exceptional set", f"{nf} (figure), N up to {max(ns)}"))
        save_planned(step, fig, tmp, "exceptional_set")
        return {"phi_max_N": c.phi[-1].tolist(), "line_density_max_N": density[-1],
                "line_samples": int(len(lines.points))}
