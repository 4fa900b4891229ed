"""`[outputs.intensity]`: the intensity of segregation I(n) on a shell, in a band of shells
or in the volume, with its tau-bias fit and figure; and the curve pieces the Péclet sweep
shares (`volume_curve`, `volume_floor`).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import final

import jax
import numpy as np

from tumbler_ode.analysis import band, mixing, volume
from tumbler_ode.scenes.outputs.base import (
    Engine,
    Output,
    Step,
    mem_points,
    save_planned,
    scene_title,
)
from tumbler_ode.scenes.scene import Scene, n_tracers, tracer_points


def _write_curve(step: Step, tmp: Path, I, left, **extra):
    """Write `intensity.csv` (n, I, left_out at full precision; with `outside_band=`, the
    band measure's count outside the band as a fourth column) and, if planned, the
    tau-bias fit (`intensity_fit.json`). **Returns:** `(summary, fit or None)`."""
    cols, head, fmt = [np.arange(len(I)), I, left], "n,I,left_out", ["%d", "%.17g", "%d"]
    out = extra.pop("outside_band", None)
    if out is not None:   # the band measure: the part of left_out outside the band
        cols, head, fmt = cols + [out], head + ",outside_band", fmt + ["%d"]
        extra["outside_band_last"] = int(out[-1])
    np.savetxt(step.path(tmp, "intensity.csv"), np.column_stack(cols), delimiter=",",
               header=head, comments="", fmt=fmt)
    summary = {"I_first": float(I[0]), "I_last": float(I[-1]),
               "left_out_max": int(left.max()), **extra}
    fit = None
    if "intensity_fit.json" in step.files:
        fit = mixing.fit_tau_bias(I)
        summary["fit"] = {**fit._asdict(), "statuses": list(fit.statuses)}
        step.path(tmp, "intensity_fit.json").write_text(json.dumps(summary["fit"], indent=2)
                                                        + "\n")
    return summary, fit


def _intensity_files(s: dict) -> tuple[str, ...]:
    return ("intensity.csv",) + (("intensity_fit.json",) if s["fit"] else ()) + (
        ("intensity.png",) if s["plot"] else ())


def volume_curve(scene: Scene, eng: Engine, method, p: int):
    """`(I, left_out)` in the volume (`[tracers] kind = "volume"`), `n = 0..p`: the exact
    map streams through the compiled volume kernel (`volume.intensity_curve_volume`, no
    trajectory); an SDE integrates the trajectory once (`diffusion.trajectory`, the same
    paths as period by period) and bins it (`volume.intensity_from_trajectory`)."""
    tr = scene.tracers
    K, N, M, Mr = tr["K"], tr["N"], tr["M"], tr["Mr"]
    if method.diffuses:
        pts, gray = tracer_points(scene)
        traj = method.trajectory(pts, eng.protocol, p).points
        I, left, _ = volume.intensity_from_trajectory(traj, gray, eng.protocol, K=K, N=N)
        return np.asarray(I), np.asarray(left)
    c = volume.intensity_curve_volume(eng.protocol, p, K, N, M, Mr)
    return np.asarray(c.I[0]), np.asarray(c.left_out[0])


def volume_floor(tr) -> float:
    """`1 / (Mr M^2)`: the intensity of a random arrangement of the tracers of one bin."""
    return 1.0 / (tr["Mr"] * tr["M"] ** 2)


@functools.cache
def _intensity_left_fn():
    def f(pts, gray, rbar, eps, N):
        return mixing.intensity(pts, gray, rbar, eps, N), mixing.bin_counts(
            pts, gray, rbar, eps, N)[2]

    return jax.jit(f, static_argnames=("N",))


def _intensity_left(pts, gray, rbar, eps, N):
    return _intensity_left_fn()(pts, gray, rbar, eps, N)


def subset(n: int, m: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, m)).round().astype(int))


@final
class Intensity(Output):
    """`[outputs.intensity]`: I(n), n = 0..p, on a shell (streamed, no trajectory) or in
    the volume, with its tau-bias fit and figure if asked."""

    name = "intensity"

    def check(self, d, g):
        """Not with the PWI; a shell or the volume; then `periods` (the base)."""
        self.refuse_pwi(g)
        kind = d["tracers"]["kind"]
        if kind not in ("shell", "volume"):
            g.err("[outputs.intensity]", f"needs shell tracers ([tracers] kind = 'shell') or "
                  f"volume tracers (kind = 'volume'), got {kind!r}")
        return super().check(d, g)

    def plan(self, scene, ctx):
        s, tr, n_tr = self.spec(scene), scene.tracers, ctx.n_tracers
        if tr["kind"] == "volume":
            p, K, N, M, Mr = s["periods"], tr["K"], tr["N"], tr["M"], tr["Mr"]
            sde = ctx.engine.method.diffuses
            return self.make_step(
                f"I(n), n = 0..{p}, in the volume ({K} x {N} x {N} equal-volume bins, {Mr} x "
                f"{M} x {M} tracers per bin)" + (" and its tau-bias fit" if s["fit"] else ""),
                ctx.how, n_tr, p, 2 * n_tr * p,
                (f"the trajectory ({p + 1} x {n_tr} x 3), then I(n) and the left-out count"
                 if sde else
                 "I(n) and the left-out count per period (streamed, no trajectory)"),
                ctx.integrated, _intensity_files(s),
                mem_points(n_tr) + (p + 1) * (n_tr * 24 + 16 if sde else 16))
        p, N, M = s["periods"], tr["N"], tr["M"]
        where = (f"in the band of shell labels {tr['rbar']:g} +- {tr['band_width']:g} "
                 "(seeded on the shell" if "band_width" in tr else
                 f"on shell Rbar = {tr['rbar']:g} (")
        return self.make_step(
            f"I(n), n = 0..{p}, {where}{N}x{N} bins, {M}x{M} "
            "tracers per bin)" + (" and its tau-bias fit" if s["fit"] else ""),
            ctx.how, n_tr, p, 2 * n_tr * p,
            "I(n) and the left-out count per period; positions of the current period only "
            "(streamed, no trajectory)", ctx.integrated, _intensity_files(s),
            mem_points(n_tr) + (p + 1) * (16 if ctx.engine.exact else 80))

    def run(self, step, scene, eng, tmp):
        if scene.tracers["kind"] == "volume":
            return self._run_volume(step, scene, eng, tmp)
        tr, p = scene.tracers, step.periods
        rbar, eps, N, M = tr["rbar"], scene.eps_z, tr["N"], tr["M"]
        if "band_width" in tr:
            return self._run_band(step, scene, eng, tmp)
        if eng.exact and eng.protocol.is_symmetric:
            # the one compiled kernel of every entry point: the same numbers as the API and
            # the study
            c = mixing.intensity_curve(rbar, eng.protocol, p, N=N, M=M)
            I, left = np.asarray(c.I), np.asarray(c.left_out)
        else:  # stream period by period through the scene's method
            pts, gray = tracer_points(scene)
            I, left = [], []
            for n in range(p + 1):
                if n:
                    pts = eng.advance(pts, 1)
                i_n, l_n = _intensity_left(pts, gray, rbar, eps, N)
                I.append(float(i_n))
                left.append(int(l_n))
            I, left = np.asarray(I), np.asarray(left)
        summary, fit = _write_curve(step, tmp, I, left, tracers=N * N * M * M)
        if step.formats("intensity"):
            from tumbler_ode import (
                plotting,  # heavy: matplotlib, imported only when a figure is drawn
            )

            fig = plotting.intensity_figure(
                I, fit, M=M, title=scene_title(scene, r"$\mathcal{I}(n)$", f"0..{p}"))
            save_planned(step, fig, tmp, "intensity")
        return summary

    def _run_band(self, step, scene, eng, tmp):
        """I(n) of shell tracers in the band `Rbar +- band_width` (`band.band_intensity_curve`,
        the function of the API and the CLI: the same numbers)."""
        tr, p = scene.tracers, step.periods
        c = band.band_intensity_curve(tr["rbar"], eng.protocol, p, width=tr["band_width"],
                                      N=tr["N"], M=tr["M"], method=eng.method,
                                      progress=True)   # lines in a log when it runs long
        summary, fit = _write_curve(step, tmp, c.I, c.left_out, outside_band=c.outside_band,
                                    tracers=c.n_tracers, measure="band",
                                    band_width=c.width)
        if step.formats("intensity"):
            from tumbler_ode import (
                plotting,  # heavy: matplotlib, imported only when a figure is drawn
            )

            what = rf"$\mathcal{{I}}(n)$ in the band $\bar R \pm$ {c.width:g}"
            if eng.method.diffuses:
                from tumbler_ode.effects import (
                    diffusion,  # lazy: a deterministic scene never imports the SDE module
                )

                what += f", Pe = {diffusion.peclet(eng.method.D):g}"
            fig = plotting.intensity_figure(c.I, fit, M=tr["M"], title=scene_title(
                scene, what, f"0..{p}").replace(": ", ":\n", 1))
            save_planned(step, fig, tmp, "intensity")
        return summary

    def _run_volume(self, step, scene, eng, tmp):
        """I(n) in the volume (`[tracers] kind = "volume"`), for the exact map or the
        SDE."""
        p = step.periods
        I, left = volume_curve(scene, eng, eng.method, p)
        summary, fit = _write_curve(step, tmp, I, left, tracers=n_tracers(scene),
                                    measure="volume")
        if step.formats("intensity"):
            from tumbler_ode import (
                plotting,  # heavy: matplotlib, imported only when a figure is drawn
            )

            what = r"$\mathcal{I}(n)$ in the volume"
            if eng.method.diffuses:
                from tumbler_ode.effects import (
                    diffusion,  # lazy: a deterministic scene never imports the SDE module
                )

                what += f", Pe = {diffusion.peclet(eng.method.D):g} (diffusion in the " \
                        f"{eng.method.where})"
            fig = plotting.volume_intensity_figure(
                I, fit, volume_floor(scene.tracers),
                title=scene_title(scene, what, f"0..{p}").replace(": ", ":\n", 1))
            save_planned(step, fig, tmp, "intensity")
        return summary
