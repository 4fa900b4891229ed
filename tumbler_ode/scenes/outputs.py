"""The outputs of a scene: one class per output kind, with `plan` and `run`, and the
registry `OUTPUTS` (the name of `[outputs.NAME]` -> its class).

The pattern is scipy's `_ivp` / diffrax's: a small abstract base (`Output`) and final
subclasses. `Output.plan(scene, ctx)` returns the output's `Step` (what it computes and
why, its method, points and periods, its cost in single-rotation maps, what it keeps in
memory, whether it runs an integrator, the files it writes); `Output.run(step, scene, eng,
tmp)` consumes that step: it writes exactly `step.files` into `tmp` (the runner checks) and
returns a summary for the manifest, and the manifest's cost of the step is `step.maps`.
The plan is the only description of a step. The figures are drawn by `tumbler_ode.plotting`
(`*_figure`); the outputs compute what they show.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import json
from pathlib import Path
from typing import ClassVar, final

import numpy as np

from tumbler_ode.core import exact, shells
from tumbler_ode.integrators import rigid
from tumbler_ode.scenes.engine import DIFFUSION_METHODS, _Engine, scene_protocol
from tumbler_ode.scenes.parse import Scene, _n_tracers, _tracer_points
from tumbler_ode.scenes.schema import _FORMATS, SceneError

# --------------------------------------------------------------------------------------
# The step and the base class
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
      temporaries of the map, kept trajectories, curves);
    - `output`: the `Output` that planned the step and runs it (not part of `as_dict`).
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
    output: Output | None = dataclasses.field(default=None, compare=False, repr=False)

    def as_dict(self) -> dict:
        """The step as plain data (what the manifest's `plan` records)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name != "output"}

    def path(self, tmp: Path, name: str) -> Path:
        """`tmp / name` for one of the step's planned files (`RuntimeError` for a file the
        plan does not list)."""
        if name not in self.files:
            raise RuntimeError(f"step {self.name}: {name} is not one of its planned files "
                               f"({', '.join(self.files)})")
        return Path(tmp) / name

    def formats(self, stem: str) -> tuple[str, ...]:
        """The image formats of the planned figure `stem` (`()`: no figure planned)."""
        return tuple(f.rsplit(".", 1)[1] for f in self.files
                     if f.rsplit(".", 1)[0] == stem and f.rsplit(".", 1)[1] in _FORMATS)


@dataclasses.dataclass
class PlanContext:
    """What the steps of one plan share: the engine (the scene's method and protocol), its
    description and whether it integrates, the tracer count, and the orbit searches planned
    so far (a later orbit output reuses an earlier search)."""

    scene: Scene
    engine: _Engine
    how: str
    integrated: bool
    n_tracers: int
    searched: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def of(cls, scene: Scene) -> PlanContext:
        eng = _Engine(scene)
        return cls(scene, eng, eng.describe(), eng.method.integrated, _n_tracers(scene))

    def search(self, k: int, seeds: int, iterations: int = 30,
               tol: float = 1e-12) -> tuple[int, str]:
        """The maps and the description of the orbit search of periods `1..k` (0 maps when
        an earlier step of the plan searches as far with the same settings)."""
        key = (seeds, iterations, tol)
        if self.searched.get(key, 0) >= k:
            return 0, "the orbit search of an earlier step (reused)"
        self.searched[key] = k
        return search_maps(seeds, iterations, range(1, k + 1)), (
            f"an orbit search of periods 1..{k} ({seeds} seeds x 8 SD matrices x 2 betas, "
            f"{iterations} Davidchack-Lai + Newton steps)")


class Output(abc.ABC):
    """One output kind (`[outputs.NAME]`): `plan` returns its `Step`, `run` consumes it.

    Subclasses are final and stateless; `name` is the key of `[outputs.NAME]`."""

    name: ClassVar[str]

    def spec(self, scene: Scene) -> dict:
        """The output's table as parsed (defaults filled in)."""
        return scene.outputs[self.name]

    def make_step(self, computes: str, method: str, points: int, periods: int, maps: int,
             stores: str, integrator: bool, files: tuple[str, ...], memory: int) -> Step:
        """The output's `Step` (`why`: its table)."""
        return Step(self.name, computes, f"[outputs.{self.name}]", method, int(points),
                    int(periods), int(maps), stores, bool(integrator), tuple(files),
                    int(memory), output=self)

    @abc.abstractmethod
    def plan(self, scene: Scene, ctx: PlanContext) -> Step:
        """The step that computes this output of `scene`."""

    @abc.abstractmethod
    def run(self, step: Step, scene: Scene, eng: _Engine, tmp: Path) -> dict:
        """Compute `step` with the engine `eng`, write exactly `step.files` into `tmp`.

        **Returns:** the step's summary (JSON-able; recorded in the manifest)."""


# --------------------------------------------------------------------------------------
# Shared pieces
# --------------------------------------------------------------------------------------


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


def _figure_files(stem: str, formats) -> tuple[str, ...]:
    return tuple(f"{stem}.{f}" for f in formats)


def _title(scene: Scene, what: str, n) -> str:
    """`"<scene>, <what>: θz = .., θx = .., R̄ = .., ε = .., n = .."` (`plotting.param_title`)."""
    from tumbler_ode import plotting

    tr = scene.tracers
    rbar = tr.get("rbar") if tr.get("kind") == "shell" else None
    pwi = scene.flowing_layer and scene.eps_z is None   # the zero-thickness limit
    if pwi:
        what += r", $\epsilon \to 0$"
    return plotting.param_title(rbar, scene_protocol(scene), n,
                                layer=scene.flowing_layer and not pwi,
                                prefix=f"{scene.name}, {what}")


def _save_fig(fig, tmp: Path, stem: str, formats) -> list[str]:
    from tumbler_ode import plotting

    return [p.name for p in plotting.save_figure(fig, tmp / stem, formats=tuple(formats))]


def _save_planned(step: Step, fig, tmp: Path, stem: str) -> None:
    """Save `fig` in the formats the plan lists for `stem` (and close it)."""
    _save_fig(fig, tmp, stem, step.formats(stem))


def _write_curve(step: Step, tmp: Path, I, left, **extra):
    """Write `intensity.csv` (n, I, left_out at full precision; with `outside_band=`, the
    band measure's count outside the band as a fourth column) and, if planned, the
    tau-bias fit (`intensity_fit.json`). **Returns:** `(summary, fit or None)`."""
    from tumbler_ode.analysis import mixing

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


def _volume_curve(scene: Scene, eng: _Engine, method, p: int):
    """`(I, left_out)` in the volume (`[tracers] kind = "volume"`), `n = 0..p`: the exact
    map streams through the compiled volume kernel (`volume.intensity_curve_volume`, no
    trajectory); an SDE integrates the trajectory once (`diffusion.trajectory`, the same
    paths as period by period) and bins it (`diffusion.intensity_from_trajectory`)."""
    from tumbler_ode.analysis import volume

    tr = scene.tracers
    K, N, M, Mr = tr["K"], tr["N"], tr["M"], tr["Mr"]
    if isinstance(method, DIFFUSION_METHODS):
        from tumbler_ode.effects import diffusion

        pts, gray = _tracer_points(scene)
        traj = method.trajectory(pts, eng.protocol, p)
        I, left, _ = diffusion.intensity_from_trajectory(traj, gray, eng.protocol, K=K, N=N)
        return np.asarray(I), np.asarray(left)
    c = volume.intensity_curve_volume(eng.protocol, p, K, N, M, Mr)
    return np.asarray(c.I[0]), np.asarray(c.left_out[0])


def _volume_floor(tr) -> float:
    """`1 / (Mr M^2)`: the intensity of a random arrangement of the tracers of one bin."""
    return 1.0 / (tr["Mr"] * tr["M"] ** 2)


@functools.cache
def _intensity_left_fn():
    import jax

    from tumbler_ode.analysis import mixing

    def f(pts, gray, rbar, eps, N):
        return mixing.intensity(pts, gray, rbar, eps, N), mixing.bin_counts(
            pts, gray, rbar, eps, N)[2]

    return jax.jit(f, static_argnames=("N",))


def _intensity_left(pts, gray, rbar, eps, N):
    return _intensity_left_fn()(pts, gray, rbar, eps, N)


def _subset(n: int, m: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, m)).round().astype(int))


# --------------------------------------------------------------------------------------
# Mixing: I(n), patterns, Poincaré sections, trajectories, FTLE, comparisons
# --------------------------------------------------------------------------------------


@final
class Intensity(Output):
    """`[outputs.intensity]`: I(n), n = 0..p, on a shell (streamed, no trajectory) or in
    the volume, with its tau-bias fit and figure if asked."""

    name = "intensity"

    def plan(self, scene, ctx):
        s, tr, n_tr = self.spec(scene), scene.tracers, ctx.n_tracers
        if tr["kind"] == "volume":
            p, K, N, M, Mr = s["periods"], tr["K"], tr["N"], tr["M"], tr["Mr"]
            sde = isinstance(ctx.engine.method, DIFFUSION_METHODS)
            return self.make_step(
                f"I(n), n = 0..{p}, in the volume ({K} x {N} x {N} equal-volume bins, {Mr} x "
                f"{M} x {M} tracers per bin)" + (" and its tau-bias fit" if s["fit"] else ""),
                ctx.how, n_tr, p, 2 * n_tr * p,
                (f"the trajectory ({p + 1} x {n_tr} x 3), then I(n) and the left-out count"
                 if sde else
                 "I(n) and the left-out count per period (streamed, no trajectory)"),
                ctx.integrated, _intensity_files(s),
                _mem_points(n_tr) + (p + 1) * (n_tr * 24 + 16 if sde else 16))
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
            _mem_points(n_tr) + (p + 1) * (16 if ctx.engine.exact else 80))

    def run(self, step, scene, eng, tmp):
        if scene.tracers["kind"] == "volume":
            return self._run_volume(step, scene, eng, tmp)
        from tumbler_ode.analysis import mixing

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
            pts, gray = _tracer_points(scene)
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
            from tumbler_ode import plotting

            fig = plotting.intensity_figure(I, fit, M=M,
                                            title=_title(scene, r"$\mathcal{I}(n)$", f"0..{p}"))
            _save_planned(step, fig, tmp, "intensity")
        return summary

    def _run_band(self, step, scene, eng, tmp):
        """I(n) of shell tracers in the band `Rbar +- band_width` (`band.band_intensity_curve`,
        the function of the API and the CLI: the same numbers)."""
        from tumbler_ode.analysis import band

        tr, p = scene.tracers, step.periods
        c = band.band_intensity_curve(tr["rbar"], eng.protocol, p, width=tr["band_width"],
                                      N=tr["N"], M=tr["M"], method=eng.method)
        summary, fit = _write_curve(step, tmp, c.I, c.left_out, outside_band=c.outside_band,
                                    tracers=c.n_tracers, measure="band",
                                    band_width=c.width)
        if step.formats("intensity"):
            from tumbler_ode import plotting

            what = rf"$\mathcal{{I}}(n)$ in the band $\bar R \pm$ {c.width:g}"
            if isinstance(eng.method, DIFFUSION_METHODS):
                from tumbler_ode.effects import diffusion

                what += f", Pe = {diffusion.peclet(eng.method.D):g}"
            fig = plotting.intensity_figure(c.I, fit, M=tr["M"], title=_title(
                scene, what, f"0..{p}").replace(": ", ":\n", 1))
            _save_planned(step, fig, tmp, "intensity")
        return summary

    def _run_volume(self, step, scene, eng, tmp):
        """I(n) in the volume (`[tracers] kind = "volume"`), for the exact map or the
        SDE."""
        p = step.periods
        I, left = _volume_curve(scene, eng, eng.method, p)
        summary, fit = _write_curve(step, tmp, I, left, tracers=_n_tracers(scene),
                                    measure="volume")
        if step.formats("intensity"):
            from tumbler_ode import plotting

            what = r"$\mathcal{I}(n)$ in the volume"
            if isinstance(eng.method, DIFFUSION_METHODS):
                from tumbler_ode.effects import diffusion

                what += f", Pe = {diffusion.peclet(eng.method.D):g} (diffusion in the " \
                        f"{eng.method.where})"
            fig = plotting.volume_intensity_figure(
                I, fit, _volume_floor(scene.tracers),
                title=_title(scene, what, f"0..{p}").replace(": ", ":\n", 1))
            _save_planned(step, fig, tmp, "intensity")
        return summary


@final
class Pattern(Output):
    """`[outputs.pattern]`: the mixing pattern after `periods` periods (final positions
    only), optionally the points."""

    name = "pattern"

    def plan(self, scene, ctx):
        s = self.spec(scene)
        n_p = scene.tracers["N"] ** 2 * s["M"] ** 2
        return self.make_step(
            f"mixing pattern after {s['periods']} periods ({n_p} tracers, M = {s['M']})",
            ctx.how, n_p, s["periods"], 2 * n_p * s["periods"], "final positions only",
            ctx.integrated, _figure_files("pattern", s["formats"])
            + (("pattern.npz",) if s["save_points"] else ()), _mem_points(n_p))

    def run(self, step, scene, eng, tmp):
        from tumbler_ode import plotting

        s, tr = self.spec(scene), scene.tracers
        rbar, eps = tr["rbar"], scene.eps_z
        pts, gray = shells.seed_tracers(rbar, eps, tr["N"], s["M"])
        final = eng.advance(np.asarray(pts), step.periods)
        fig, left = plotting.pattern_figure(final, np.asarray(gray), rbar, eps,
                                            title=_title(scene, "pattern", step.periods))
        _save_planned(step, fig, tmp, "pattern")
        if "pattern.npz" in step.files:
            np.savez_compressed(step.path(tmp, "pattern.npz"), points=final,
                                gray=np.asarray(gray))
        return {"tracers": len(final), "left_out": left}


@final
class Poincare(Output):
    """`[outputs.poincare]`: the stroboscopic iterates of seeds on the shell (or of the
    tracers), and their figure; no other tracer is advanced."""

    name = "poincare"

    def plan(self, scene, ctx):
        s = self.spec(scene)
        n_s = s.get("seeds", ctx.n_tracers)
        seeds = f"{n_s} seeds on the shell" if scene.tracers["kind"] == "shell" else \
            f"{n_s} tracers"
        return self.make_step(
            f"Poincare section: {seeds}, {s['periods']} periods", ctx.how, n_s, s["periods"],
            2 * n_s * s["periods"], f"the seeds' iterates ({s['periods'] + 1} x {n_s} x 3); "
            "no other tracer is advanced", ctx.integrated,
            ("poincare.npz",) + _figure_files("poincare", s["formats"]),
            _mem_points(n_s) + 2 * (s["periods"] + 1) * n_s * 24)

    def run(self, step, scene, eng, tmp):
        from tumbler_ode import plotting

        s, tr = self.spec(scene), scene.tracers
        if tr["kind"] == "shell":
            seeds = plotting.poincare_seeds(tr["rbar"], scene.eps_z, s["seeds"])
        else:
            seeds, _ = _tracer_points(scene)
        ns, it = eng.trajectory(seeds, step.periods)
        np.savez_compressed(step.path(tmp, "poincare.npz"), periods=ns, iterates=it)
        title = _title(scene, f"Poincaré, {len(seeds)} seeds", f"0..{step.periods}")
        if tr["kind"] == "shell":
            fig = plotting.poincare_figure(it, tr["rbar"], scene.eps_z, title=title)
        else:
            fig = plotting.points_poincare_figure(it, title=title)
        _save_planned(step, fig, tmp, "poincare")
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
            _mem_points(n_tr) + (s["periods"] + 1 + k) * n_tr * 24)

    def run(self, step, scene, eng, tmp):
        pts, gray = _tracer_points(scene)
        ns, traj = eng.trajectory(pts, step.periods, self.spec(scene)["every"])
        extra = {} if gray is None else {"gray": gray}
        np.savez_compressed(step.path(tmp, "trajectories.npz"), periods=ns, points=traj,
                            **extra)
        return {"shape": list(traj.shape)}


@final
class FTLE(Output):
    """`[outputs.ftle]`: the finite-time Lyapunov exponent on an equal-area grid of the
    shell, and its regular fraction (exact map, forward-mode Jacobians)."""

    name = "ftle"

    def plan(self, scene, ctx):
        s = self.spec(scene)
        n_f = s["n_phi"] * s["n_y"]
        return self.make_step(
            f"FTLE after {s['periods']} periods on a {s['n_phi']} x {s['n_y']} equal-area "
            f"grid of shell Rbar = {scene.tracers['rbar']:g}, and its regular fraction",
            "exact map, Jacobians by forward-mode autodiff (ftle.ftle_field)", n_f,
            s["periods"], 2 * n_f * s["periods"], "the FTLE field (n_y x n_phi)", False,
            ("ftle.npz",) + _figure_files("ftle", s["formats"]), n_f * 8 * 64)

    def run(self, step, scene, eng, tmp):
        from tumbler_ode import plotting
        from tumbler_ode.analysis import ftle

        s, n = self.spec(scene), step.periods
        f = ftle.ftle_field(scene.tracers["rbar"], eng.protocol, n, s["n_phi"], s["n_y"])
        thr = s.get("threshold", 2.0 * np.log(n) / n if n > 1 else 0.0)
        regular = float(np.mean(f.ftle < thr))
        np.savez_compressed(step.path(tmp, "ftle.npz"), phi=f.phi, y=f.y, ftle=f.ftle,
                            threshold=thr)
        fig = plotting.ftle_figure(f, title=_title(scene, "FTLE", n)
                                   + f"\nregular fraction {regular:.3f} (FTLE < {thr:.3g})")
        _save_planned(step, fig, tmp, "ftle")
        return {"regular_fraction": regular, "threshold": thr,
                "ftle_mean": float(np.nanmean(f.ftle)), "ftle_max": float(np.nanmax(f.ftle))}


@final
class Comparison(Output):
    """`[outputs.comparison]`: the exact answer (the exact map, or the rigid rotation
    without the flowing layer) against the scene's integrator, after each period."""

    name = "comparison"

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
            _mem_points(n_c) + 2 * s["periods"] * n_c * 8 * 4)

    def run(self, step, scene, eng, tmp):
        pts, _ = _tracer_points(scene)
        pts = pts[_subset(len(pts), self.spec(scene)["max_points"])]
        periods = step.periods
        if scene.flowing_layer:
            from tumbler_ode.integrators import compare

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
            from tumbler_ode import plotting

            fig = plotting.comparison_figure(
                per_max, summary["period_median"],
                title=_title(scene, "comparison", f"1..{periods}") + f"\n{eng.describe()}")
            _save_planned(step, fig, tmp, "comparison")
        return {"max_error": summary["max_error"], "points": len(pts)}


# --------------------------------------------------------------------------------------
# Effects: the Péclet sweep (SDE), the exceptional set of the PWI
# --------------------------------------------------------------------------------------


@final
class Peclet(Output):
    """`[outputs.peclet]`: I(n) in the volume and its tau-bias fit for each Pe = 1/D (the
    scene's SDE with D = 1/Pe, the same seed: the same Brownian paths scaled by sqrt(2 D)),
    and at Pe = inf the exact map on the same tracers."""

    name = "peclet"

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
                _mem_points(n_tr) + k * (p + 1) * 40)
        return self.make_step(
            f"I(n), n = 0..{p}, in the volume ({tr['K']} x {tr['N']} x {tr['N']} bins) for "
            f"Pe = {pes}, and the tau-bias fit of each",
            f"{m.describe().split(' D=')[0]} seed={m.seed}, D = 1/Pe in the {m.where}"
            + ("; Pe = inf: exact map" if s["deterministic"] else ""), n_tr, p,
            2 * n_tr * p * k, f"{k} curves I(n); the trajectory of one Pe at a time "
            f"({p + 1} x {n_tr} x 3)", True,
            ("peclet.csv", "peclet_curves.csv") + (("peclet.png",) if s["plot"] else ()),
            _mem_points(n_tr) + (p + 1) * n_tr * 24 + k * (p + 1) * 16)

    def run(self, step, scene, eng, tmp):
        from tumbler_ode.analysis import mixing
        from tumbler_ode.effects import diffusion
        from tumbler_ode.integrators.methods import Exact

        s, m, p = self.spec(scene), eng.method, step.periods
        if scene.tracers["kind"] == "shell":
            return self._run_band(step, scene, eng, tmp)
        runs = [(float(pe), m.with_diffusion(diffusion.diffusivity(pe))) for pe in s["pe"]]
        if s["deterministic"]:
            runs.append((float("inf"), Exact()))
        rows, curves = [], []
        for pe, method in runs:
            I, left = _volume_curve(scene, eng, method, p)
            f = mixing.fit_tau_bias(I)
            curves.append(I)
            D = method.D if isinstance(method, DIFFUSION_METHODS) else 0.0
            rows.append({"Pe": pe, "D": D, "tau": float(f.tau), "bias": float(f.bias),
                         "r2": float(f.r2), "rmse": float(f.rmse), "status": str(f.status),
                         "I_last": float(I[-1]), "left_out_max": int(left.max())})
        _write_peclet(step, tmp, rows, curves)
        if step.formats("peclet"):
            from tumbler_ode import plotting

            fig = plotting.peclet_figure(
                rows, curves, _volume_floor(scene.tracers),
                label=f"diffusion in the {m.where} ({m.describe().split(' D=')[0]})",
                title=_title(scene, f"Péclet sweep, {_n_tracers(scene)} tracers", f"0..{p}"))
            _save_planned(step, fig, tmp, "peclet")
        return {"rows": rows}


    def _run_band(self, step, scene, eng, tmp):
        """The sweep of shell tracers in the band `Rbar +- band_width`
        (`band.peclet_sweep`, the function of the API and the CLI: the same numbers)."""
        from tumbler_ode.analysis import band

        s, tr, m, p = self.spec(scene), scene.tracers, eng.method, step.periods
        sw = band.peclet_sweep(tr["rbar"], eng.protocol, p, s["pe"], method=m,
                               width=tr["band_width"], N=tr["N"], M=tr["M"],
                               deterministic=s["deterministic"])
        rows = sw.rows()
        _write_peclet(step, tmp, rows, list(sw.I))
        if step.formats("peclet"):
            from tumbler_ode import plotting

            fig = plotting.peclet_figure(
                rows, list(sw.I), 1.0 / tr["M"] ** 2, label=m.describe().split(" D=")[0],
                measure=f"band {tr['rbar']:g} $\\pm$ {tr['band_width']:g}",
                title=_title(scene, f"Péclet sweep, {_n_tracers(scene)} tracers", f"0..{p}"))
            _save_planned(step, fig, tmp, "peclet")
        return {"rows": rows}


def _write_peclet(step: Step, tmp: Path, rows: list, curves: list) -> None:
    """`peclet.csv` and `peclet_curves.csv` (`band.write_sweep`)."""
    from tumbler_ode.analysis import band

    band.write_sweep(rows, curves, step.path(tmp, "peclet.csv"),
                     step.path(tmp, "peclet_curves.csv"))


@final
class ExceptionalSet(Output):
    """`[outputs.exceptional_set]`: the cutting lines E_N of the PWI, their coverage
    Phi(N, d) with its Monte Carlo error, the line density Phi/d, and E_N on the Lambert
    disk."""

    name = "exceptional_set"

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
            + _figure_files("exceptional_set", s["formats"]),
            (per * max(ns) + s["samples"]) * 24 * 4)

    def run(self, step, scene, eng, tmp):
        from tumbler_ode import plotting
        from tumbler_ode.integrators import pwi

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
            fl, c, title=_title(scene, "exceptional set", f"{nf} (figure), N up to {max(ns)}"))
        _save_planned(step, fig, tmp, "exceptional_set")
        return {"phi_max_N": c.phi[-1].tolist(), "line_density_max_N": density[-1],
                "line_samples": int(len(lines.points))}


# --------------------------------------------------------------------------------------
# Dynamics on the shell: periodic orbits, their continuation, manifolds
# --------------------------------------------------------------------------------------

#: `kind` of `[outputs.branch]` -> the stability classes (`classify_trace`) it takes.
_ORBIT_KINDS = {"elliptic": ("elliptic",),
                "hyperbolic": ("hyperbolic", "reflection-hyperbolic"),
                "any": ("elliptic", "hyperbolic", "reflection-hyperbolic", "parabolic")}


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
            _mem_points(_SEARCH_BATCH * 8) + 2**20)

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
            from tumbler_ode import plotting

            bg = None
            if s["background"] == "poincare":
                seeds = plotting.poincare_seeds(rbar, eps, 16)
                bg = np.asarray(exact.trajectory(np.asarray(seeds), eng.protocol, 300))
            fig = plotting.orbits_figure(
                orbs, rbar, eps, background=bg,
                title=_title(scene, f"periodic orbits, periods 1..{kmax}",
                             None).replace(": ", ":\n", 1))
            _save_planned(step, fig, tmp, "orbits")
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
        from tumbler_ode.analysis import continuation as co
        from tumbler_ode.scenes.schema import BRANCH_PARAMETERS

        s, tr, k = self.spec(scene), scene.tracers, step.periods
        par = s["parameter"]
        lib = BRANCH_PARAMETERS[par]
        o, n_match = _pick_orbit(scene, eng, "branch", _ORBIT_KINDS[s["kind"]], s["seeds"])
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
            from tumbler_ode import plotting

            fig = plotting.branch_figure(
                b, pv, k, par, lambda v: _user_value(b.parameter, v),
                title=_title(scene, f"period-{k} orbit continued in {par}, start",
                             None).replace(": ", ":\n", 1))
            _save_planned(step, fig, tmp, "branch")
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
        from tumbler_ode.analysis import manifolds as mf

        s, tr, k = self.spec(scene), scene.tracers, step.periods
        rbar = tr["rbar"]
        o, n_match = _pick_orbit(scene, eng, "manifolds", _ORBIT_KINDS["hyperbolic"],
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
            from tumbler_ode import plotting

            fig = plotting.manifolds_figure(
                br, o, H, rbar, scene.eps_z,
                title=_title(scene, "stable and unstable manifolds", None)
                .replace(": ", ":\n", 1))
            _save_planned(step, fig, tmp, "manifolds")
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


def segregation_method(scene: Scene):
    """The scene's `[segregation]` table as a `methods.Segregation`."""
    from tumbler_ode.integrators.methods import Segregation

    s = scene.data["segregation"]
    return Segregation(S=float(s["S"]), D=float(s["D"]),
                       fractions=tuple(float(v) for v in s["fractions"]),
                       cells=tuple(int(v) for v in s["cells"]),
                       dilute=None if s["dilute"] == "none" else s["dilute"],
                       dt=float(s["dt"]), seed=int(s["seed"]))


def _segregation_figure(ns, index, floor, depth, shell_edges, shell, title: str):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.6), constrained_layout=True)
    ax[0].plot(ns, index, "o-", label="segregation index")
    ax[0].plot(ns, floor, "--", color="gray", label="random-mixing floor")
    ax[0].set_xlabel("period n")
    ax[0].set_ylabel("index (0 mixed, 1 segregated)")
    ax[0].legend()
    picks = sorted({0, len(ns) // 2, len(ns) - 1})
    t = (np.arange(depth.shape[1]) + 0.5) / depth.shape[1]
    mid = 0.5 * (shell_edges[1:] + shell_edges[:-1])
    for i in picks:
        ax[1].plot(depth[i], t, "o-", label=f"n = {ns[i]}")
        ax[2].plot(mid, shell[i], "o-", label=f"n = {ns[i]}")
    ax[1].invert_yaxis()
    ax[1].set_xlabel("large fraction c_l")
    ax[1].set_ylabel("relative depth -y/delta (0: free surface)")
    ax[1].legend()
    ax[2].set_xlabel("shell label Rbar")
    ax[2].set_ylabel("large fraction c_l")
    ax[2].legend()
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(title)
    return fig


def _segregation_patterns_figure(q, species, eps, title: str, rbars=(0.5, 0.75),
                                 width: float = 0.04):
    """The species on two shells (tracers within `width` of the label, below the cap,
    radially projected; Lambert disk seen from below) and in the slice `|z| < width`."""
    import matplotlib.pyplot as plt

    from tumbler_ode import plotting
    from tumbler_ode.effects import segregation

    q = np.asarray(q)
    big = np.asarray(species) == segregation.LARGE
    R = np.linalg.norm(q, axis=1)
    fig, ax = plt.subplots(1, 3, figsize=(15, 5), constrained_layout=True)
    colours = {True: ("tab:orange", "large"), False: ("tab:blue", "small")}
    for a, rb in zip(ax[:2], rbars, strict=True):
        sel = (np.abs(R - rb) < width) & (q[:, 1] < float(shells.y_c(rb, eps)))
        p = q[sel] * (rb / R[sel])[:, None]
        X, Z = plotting.lambert_projection(p, rb)
        for b in (False, True):
            c, lab = colours[b]
            m = big[sel] == b
            a.scatter(X[m], Z[m], s=4, c=c, label=f"{lab} ({int(m.sum())})", lw=0)
        a.set_aspect("equal")
        a.set_title(f"shell Rbar = {rb:g} (+-{width:g}), bulk zone, Lambert disk")
        a.set_xlabel("X")
        a.set_ylabel("Z")
        a.legend(fontsize=9, loc="upper right")
    sel = np.abs(q[:, 2]) < width
    for b in (False, True):
        c, lab = colours[b]
        m = sel & (big == b)
        ax[2].scatter(q[m, 0], q[m, 1], s=4, c=c, label=f"{lab} ({int(m.sum())})", lw=0)
    t = np.linspace(np.pi, 2 * np.pi, 200)
    ax[2].plot(np.cos(t), np.sin(t), "k-", lw=0.8)
    ax[2].set_aspect("equal")
    ax[2].set_title(f"slice |z| < {width:g}")
    ax[2].set_xlabel("x")
    ax[2].set_ylabel("y")
    ax[2].legend(fontsize=9, loc="lower right")
    fig.suptitle(title)
    return fig


@final
class SegregationOutput(Output):
    """`[outputs.segregation]`: size segregation (`[segregation]`, `effects.segregation`) on
    the scene's tracers: the segregation index, `c_l` against depth in the layer of the
    period's last rotation and against the shell label, every `every` periods."""

    name = "segregation"

    def plan(self, scene, ctx):
        from tumbler_ode.effects import segregation

        s, n_tr = self.spec(scene), ctx.n_tracers
        m = segregation_method(scene)
        est = segregation.estimate(n_tr, ctx.engine.protocol, s["periods"], m.dt, True)
        files = ("segregation.json",) + (("segregation.png", "segregation_patterns.png")
                                         if s["plot"] else ())
        return self.make_step(
            f"size segregation of {n_tr} tracers, periods 0..{s['periods']}: index and "
            "profiles", m.describe(), n_tr, s["periods"], int(est.maps),
            f"{s['periods'] + 1} x {n_tr} x 3 positions", True, files, int(est.memory))

    def run(self, step, scene, eng, tmp):
        from tumbler_ode.effects import segregation

        s = self.spec(scene)
        m = segregation_method(scene)
        pts, _ = _tracer_points(scene)
        r = m.run(pts, eng.protocol, step.periods, record=True)
        ns = list(range(0, step.periods + 1, s["every"]))
        if ns[-1] != step.periods:
            ns.append(step.periods)
        last = "x" if eng.protocol.order == "zx" else "z"
        eps_last = eng.protocol.eps_x if last == "x" else eng.protocol.eps_z
        index, floor, depth, shell = [], [], [], []
        edges = None
        for n in ns:
            q = r.points[n]
            i, f = segregation.segregation_index(q, r.species)
            index.append(i)
            floor.append(f)
            depth.append(segregation.depth_profile(q, r.species, float(eps_last), last,
                                                   s["depth_bins"])[0])
            edges, c, _ = segregation.shell_profile(q, r.species, float(eng.protocol.eps_z),
                                                    s["shell_bins"])
            shell.append(c)
        depth_a, shell_a = np.asarray(depth), np.asarray(shell)
        out = dict(periods=ns, index=index, floor=floor, depth_axis=last,
                   depth_profile=np.where(np.isnan(depth_a), None, depth_a).tolist(),
                   shell_edges=np.asarray(edges).tolist(),
                   shell_profile=np.where(np.isnan(shell_a), None, shell_a).tolist(),
                   peclet_s=list(r.peclet), method=m.to_dict(), tracers=len(pts),
                   large=int(np.sum(r.species == segregation.LARGE)),
                   outside=int(r.outside.sum()))
        step.path(tmp, "segregation.json").write_text(json.dumps(out, indent=1))
        if "segregation.png" in step.files:
            fig = _segregation_figure(ns, index, floor, depth_a, np.asarray(edges), shell_a,
                                      _title(scene, f"segregation Pe_s = {r.peclet[0]:.3g}",
                                             step.periods))
            fig.savefig(step.path(tmp, "segregation.png"), dpi=110)
            import matplotlib.pyplot as plt

            plt.close(fig)
            fig = _segregation_patterns_figure(
                r.points[-1], r.species, float(eng.protocol.eps_z),
                _title(scene, f"segregation patterns, Pe_s = {r.peclet[0]:.3g}", step.periods))
            fig.savefig(step.path(tmp, "segregation_patterns.png"), dpi=110)
            plt.close(fig)
        return {"index_first": index[0], "index_last": index[-1],
                "peclet_s": list(r.peclet), "outside": out["outside"]}


# --------------------------------------------------------------------------------------
# The registry
# --------------------------------------------------------------------------------------

#: `[outputs.NAME]` -> its `Output` class, in the order of `schema.OUTPUT_KINDS` (the order
#: in which a plan runs its steps).
OUTPUTS: dict[str, type[Output]] = {c.name: c for c in (
    Intensity, Pattern, Poincare, Trajectories, FTLE, Comparison, Peclet, SegregationOutput,
    ExceptionalSet, Orbits, Branch, Manifolds)}
