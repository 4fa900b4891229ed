"""The outputs: one runner per output kind (`RUNNERS`), each consuming its planned `Step`
and returning the files it wrote and a summary.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from tumbler_ode.core import shells
from tumbler_ode.integrators import rigid
from tumbler_ode.scenes.parse import Scene, _tracer_points  # noqa: F401
from tumbler_ode.scenes.plan import scene_protocol  # noqa: F401


def _title(scene: Scene, what: str, n) -> str:
    """`"<scene>, <what>: θz = .., θx = .., R̄ = .., ε = .., n = .."` (`plotting.param_title`)."""
    from tumbler_ode import plotting

    tr = scene.tracers
    rbar = tr.get("rbar") if tr.get("kind") == "shell" else None
    return plotting.param_title(rbar, scene_protocol(scene), n, layer=scene.flowing_layer,
                                prefix=f"{scene.name}, {what}")


def _save_fig(fig, tmp: Path, stem: str, formats) -> list[str]:
    from tumbler_ode import plotting

    return [p.name for p in plotting.save_figure(fig, tmp / stem, formats=tuple(formats))]


def _run_intensity(scene, step, eng, tmp):
    from tumbler_ode.analysis import mixing

    s, tr = scene.outputs["intensity"], scene.tracers
    rbar, eps, N, M, p = tr["rbar"], scene.eps_z, tr["N"], tr["M"], s["periods"]
    if eng.exact and eng.protocol.is_symmetric:
        # the one compiled kernel of every entry point: the same numbers as the API and
        # the study
        c = mixing.intensity_curve(rbar, eng.protocol, p, N=N, M=M)
        eng.maps += 2 * p * N * N * M * M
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
    files = ["intensity.csv"]
    np.savetxt(tmp / "intensity.csv", np.column_stack([np.arange(p + 1), I, left]),
               delimiter=",", header="n,I,left_out", comments="", fmt=["%d", "%.17g", "%d"])
    summary = {"I_first": float(I[0]), "I_last": float(I[-1]),
               "left_out_max": int(left.max()), "tracers": N * N * M * M}
    fit = None
    if s["fit"]:
        fit = mixing.fit_tau_bias(I)
        summary["fit"] = fit._asdict()
        (tmp / "intensity_fit.json").write_text(json.dumps(fit._asdict(), indent=2) + "\n")
        files.append("intensity_fit.json")
    if s["plot"]:
        import matplotlib.pyplot as plt

        from tumbler_ode import plotting

        fig, ax = plt.subplots(figsize=(5.6, 4.2), constrained_layout=True)
        title = _title(scene, r"$\mathcal{I}(n)$", f"0..{p}")
        if fit is not None:
            plotting.plot_intensity(ax, I, fit, M=M, title=title)
        else:
            ax.plot(np.arange(p + 1), I, "o", ms=2.2, mfc="none", color="k")
            ax.set_xlabel("period $n$")
            ax.set_ylabel(r"$\mathcal{I}$")
            plotting.integer_ticks(ax.xaxis)
            ax.set_title(title, fontsize=8)
        files += _save_fig(fig, tmp, "intensity", ("png",))
    return files, summary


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


def _run_pattern(scene, step, eng, tmp):
    import matplotlib.pyplot as plt

    from tumbler_ode import plotting

    s, tr = scene.outputs["pattern"], scene.tracers
    rbar, eps = tr["rbar"], scene.eps_z
    pts, gray = shells.seed_tracers(rbar, eps, tr["N"], s["M"])
    final = eng.advance(np.asarray(pts), s["periods"])
    fig, ax = plt.subplots(figsize=(5.4, 4.6), constrained_layout=True)
    left = plotting.plot_pattern(ax, final, np.asarray(gray), rbar, eps,
                                 title=_title(scene, "pattern", s["periods"]))
    files = _save_fig(fig, tmp, "pattern", s["formats"])
    if s["save_points"]:
        np.savez_compressed(tmp / "pattern.npz", points=final, gray=np.asarray(gray))
        files.append("pattern.npz")
    return files, {"tracers": len(final), "left_out": left}


def _run_poincare(scene, step, eng, tmp):
    import matplotlib.pyplot as plt

    s, tr = scene.outputs["poincare"], scene.tracers
    if tr["kind"] == "shell":
        from tumbler_ode import plotting

        seeds = plotting.poincare_seeds(tr["rbar"], scene.eps_z, s["seeds"])
    else:
        seeds, _ = _tracer_points(scene)
    ns, it = eng.trajectory(seeds, s["periods"])
    np.savez_compressed(tmp / "poincare.npz", periods=ns, iterates=it)
    if tr["kind"] == "shell":
        fig, ax = plt.subplots(figsize=(4.8, 4.8), constrained_layout=True)
        plotting.plot_poincare(ax, it, tr["rbar"], scene.eps_z,
                               title=_title(scene, f"Poincaré, {len(seeds)} seeds",
                                            f"0..{s['periods']}"))
    else:
        fig, axs = plt.subplots(1, 2, figsize=(8.0, 4.0), constrained_layout=True)
        for ax, (a, b, la, lb) in zip(axs, ((0, 2, "x", "z"), (0, 1, "x", "y")), strict=True):
            for k in range(it.shape[1]):
                ax.plot(it[:, k, a], it[:, k, b], ".", ms=1.0)
            ax.set_aspect("equal")
            ax.set_xlabel(la)
            ax.set_ylabel(lb)
        fig.suptitle(_title(scene, f"Poincaré, {len(seeds)} seeds", f"0..{s['periods']}"),
                     fontsize=9)
    files = ["poincare.npz"] + _save_fig(fig, tmp, "poincare", s["formats"])
    return files, {"seeds": len(seeds), "iterates": int(it.shape[0])}


def _run_trajectories(scene, step, eng, tmp):
    s = scene.outputs["trajectories"]
    pts, gray = _tracer_points(scene)
    ns, traj = eng.trajectory(pts, s["periods"], s["every"])
    extra = {} if gray is None else {"gray": gray}
    np.savez_compressed(tmp / "trajectories.npz", periods=ns, points=traj, **extra)
    return ["trajectories.npz"], {"shape": list(traj.shape)}


def _run_ftle(scene, step, eng, tmp):
    import matplotlib.pyplot as plt

    from tumbler_ode.analysis import dynamics

    s, tr = scene.outputs["ftle"], scene.tracers
    rbar, n = tr["rbar"], s["periods"]
    f = dynamics.ftle_field(rbar, eng.protocol, n, s["n_phi"], s["n_y"])
    thr = s.get("threshold", 2.0 * np.log(n) / n if n > 1 else 0.0)
    regular = float(np.mean(f.ftle < thr))
    np.savez_compressed(tmp / "ftle.npz", phi=f.phi, y=f.y, ftle=f.ftle, threshold=thr)
    from tumbler_ode import plotting

    fig, ax = plt.subplots(figsize=(5.4, 4.8), constrained_layout=True)
    plotting.plot_ftle(ax, f, title=_title(scene, "FTLE", n)
                       + f"\nregular fraction {regular:.3f} (FTLE < {thr:.3g})")
    files = ["ftle.npz"] + _save_fig(fig, tmp, "ftle", s["formats"])
    eng.maps += 2 * n * f.ftle.size
    return files, {"regular_fraction": regular, "threshold": thr,
                   "ftle_mean": float(np.nanmean(f.ftle)), "ftle_max": float(np.nanmax(f.ftle))}


def _subset(n: int, m: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, m)).round().astype(int))


def _run_comparison(scene, step, eng, tmp):
    s = scene.outputs["comparison"]
    pts, _ = _tracer_points(scene)
    pts = pts[_subset(len(pts), s["max_points"])]
    periods = s["periods"]
    if scene.flowing_layer:
        from tumbler_ode.integrators import compare

        c = compare.compare(pts, eng.protocol, periods, method=eng.method)
        eng.maps += 6 * periods * len(pts)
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
        eng.maps += 2 * periods * len(pts)
        summary = {"period_max": per_max, "period_median": per_med}
        table = "\n".join([f"rigid rotation vs {eng.describe()}, {len(pts)} points",
                           f"{'period':>8} {'max error':>12} {'median error':>13}"]
                          + [f"{n + 1:>8} {a:>12.3e} {b:>13.3e}"
                             for n, (a, b) in enumerate(zip(per_max, per_med, strict=True))])
    summary = {"points": len(pts), "method": eng.describe(),
               "max_error": float(np.nanmax(per_max)) if np.isfinite(per_max).any()
               else float("nan"), **summary}
    (tmp / "comparison.json").write_text(json.dumps(summary, indent=2) + "\n")
    (tmp / "comparison.txt").write_text(table + "\n")
    files = ["comparison.json", "comparison.txt"]
    if s["plot"]:
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5.0, 3.6), constrained_layout=True)
        n = np.arange(1, periods + 1)
        ax.semilogy(n, np.maximum(per_max, 1e-17), "o-", ms=3, label="max over points")
        ax.semilogy(n, np.maximum(summary["period_median"], 1e-17), "s-", ms=3,
                    label="median")
        from tumbler_ode import plotting

        ax.set_xlabel("period $n$")
        ax.set_ylabel("|integrated - exact|")
        plotting.integer_ticks(ax.xaxis)
        ax.set_title(_title(scene, "comparison", f"1..{periods}") + f"\n{eng.describe()}",
                     fontsize=8)
        ax.legend(fontsize=7, frameon=False, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        files += _save_fig(fig, tmp, "comparison", ("png",))
    return files, {"max_error": summary["max_error"], "points": len(pts)}


_RUNNERS: dict[str, Callable] = {
    "intensity": _run_intensity,
    "pattern": _run_pattern,
    "poincare": _run_poincare,
    "trajectories": _run_trajectories,
    "ftle": _run_ftle,
    "comparison": _run_comparison,
}
