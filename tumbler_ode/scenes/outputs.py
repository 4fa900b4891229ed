"""The outputs: one runner per output kind (`RUNNERS`), each consuming its planned `Step`
and returning the files it wrote and a summary.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from tumbler_ode.core import exact, shells
from tumbler_ode.integrators import rigid
from tumbler_ode.integrators.methods import SDE
from tumbler_ode.scenes.parse import Scene, _n_tracers, _tracer_points  # noqa: F401
from tumbler_ode.scenes.plan import scene_protocol  # noqa: F401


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


def _write_curve(tmp, I, left, want_fit: bool, **extra):
    """Write `intensity.csv` (n, I, left_out at full precision) and, if asked, the tau-bias
    fit (`intensity_fit.json`). **Returns:** `(files, summary, fit or None)`."""
    from tumbler_ode.analysis import mixing

    files = ["intensity.csv"]
    np.savetxt(tmp / "intensity.csv", np.column_stack([np.arange(len(I)), I, left]),
               delimiter=",", header="n,I,left_out", comments="", fmt=["%d", "%.17g", "%d"])
    summary = {"I_first": float(I[0]), "I_last": float(I[-1]),
               "left_out_max": int(left.max()), **extra}
    fit = None
    if want_fit:
        fit = mixing.fit_tau_bias(I)
        summary["fit"] = fit._asdict()
        (tmp / "intensity_fit.json").write_text(json.dumps(fit._asdict(), indent=2) + "\n")
        files.append("intensity_fit.json")
    return files, summary, fit


def _run_intensity(scene, step, eng, tmp):
    from tumbler_ode.analysis import mixing

    s, tr = scene.outputs["intensity"], scene.tracers
    if tr["kind"] == "volume":
        return _run_intensity_volume(scene, step, eng, tmp)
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
    files, summary, fit = _write_curve(tmp, I, left, s["fit"], tracers=N * N * M * M)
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


def _volume_curve(scene, eng, method, p):
    """`(I, left_out)` in the volume (`[tracers] kind = "volume"`), `n = 0..p`: the exact
    map streams through the compiled volume kernel (`volume.intensity_curve_volume`, no
    trajectory); an SDE integrates the trajectory once (`diffusion.trajectory`, the same
    paths as period by period) and bins it (`diffusion.intensity_from_trajectory`)."""
    from tumbler_ode.analysis import volume

    tr = scene.tracers
    K, N, M, Mr = tr["K"], tr["N"], tr["M"], tr["Mr"]
    eng.maps += 2 * p * _n_tracers(scene)
    if isinstance(method, SDE):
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


def _run_intensity_volume(scene, step, eng, tmp):
    """I(n) in the volume (`[tracers] kind = "volume"`), for the exact map or the SDE."""

    s, tr = scene.outputs["intensity"], scene.tracers
    p = s["periods"]
    I, left = _volume_curve(scene, eng, eng.method, p)
    files, summary, fit = _write_curve(tmp, I, left, s["fit"], tracers=_n_tracers(scene),
                                       measure="volume")
    if s["plot"]:
        import matplotlib.pyplot as plt

        from tumbler_ode import plotting

        fig, ax = plt.subplots(figsize=(5.6, 4.2), constrained_layout=True)
        what = r"$\mathcal{I}(n)$ in the volume"
        if isinstance(eng.method, SDE):
            from tumbler_ode.effects import diffusion

            what += f", Pe = {diffusion.peclet(eng.method.D):g} (diffusion in the " \
                    f"{eng.method.where})"
        plotting.plot_intensity(ax, I, fit,
                                title=_title(scene, what, f"0..{p}").replace(": ", ":\n", 1))
        ax.axhline(_volume_floor(tr), color="0.5", lw=0.7, ls=":",
                   label=r"floor $1/(M_r M^2)$")
        ax.legend(fontsize=7, frameon=False, loc="upper center", bbox_to_anchor=(0.5, -0.2),
                  ncol=3, handlelength=1.5, columnspacing=1.0)
        files += _save_fig(fig, tmp, "intensity", ("png",))
    return files, summary


def _run_peclet(scene, step, eng, tmp):
    """The Péclet sweep: I(n) in the volume and its tau-bias fit for each Pe = 1/D (the
    scene's SDE with D = 1/Pe, the same seed: the same Brownian paths scaled by sqrt(2 D)),
    and at Pe = inf the exact map on the same tracers."""
    from tumbler_ode.analysis import mixing
    from tumbler_ode.effects import diffusion
    from tumbler_ode.integrators.methods import Exact

    s, tr, m = scene.outputs["peclet"], scene.tracers, eng.method
    p = s["periods"]
    runs = [(float(pe), m.with_diffusion(diffusion.diffusivity(pe))) for pe in s["pe"]]
    if s["deterministic"]:
        runs.append((float("inf"), Exact()))
    rows, curves = [], []
    for pe, method in runs:
        I, left = _volume_curve(scene, eng, method, p)
        f = mixing.fit_tau_bias(I)
        curves.append(I)
        D = method.D if isinstance(method, SDE) else 0.0
        rows.append({"Pe": pe, "D": D, "tau": float(f.tau), "bias": float(f.bias),
                     "r2": float(f.r2), "rmse": float(f.rmse), "status": str(f.status),
                     "I_last": float(I[-1]), "left_out_max": int(left.max())})
    keys = list(rows[0])
    with open(tmp / "peclet.csv", "w") as fh:
        fh.write(",".join(keys) + "\n")
        for r in rows:
            fh.write(",".join(f"{r[k]:.10g}" if isinstance(r[k], float) else str(r[k])
                              for k in keys) + "\n")
    np.savetxt(tmp / "peclet_curves.csv", np.column_stack([np.arange(p + 1)] + curves),
               delimiter=",", comments="", fmt="%.17g",
               header="n," + ",".join(f"I_Pe{r['Pe']:g}" for r in rows))
    files = ["peclet.csv", "peclet_curves.csv"]
    if s["plot"]:
        import matplotlib.pyplot as plt

        from tumbler_ode import plotting

        fig, axes = plt.subplots(1, 3, figsize=(13.0, 4.2), constrained_layout=True)
        fin = [r for r in rows if np.isfinite(r["Pe"])]
        det = [r for r in rows if not np.isfinite(r["Pe"])]
        pe = [r["Pe"] for r in fin]
        for ax, key, lab in ((axes[0], "bias", "bias"), (axes[1], "tau", r"$\tau$ (periods)")):
            ax.semilogx(pe, [r[key] for r in fin], "o-", color="C0", ms=4,
                        label=f"diffusion in the {m.where} (SDE {m.solver}, dt = {m.dt:g})")
            bad = [r for r in fin if r["status"] != "ok"]
            if bad:   # fits the fitter flags (still decaying, instant, ...): open markers
                ax.plot([r["Pe"] for r in bad], [r[key] for r in bad], "o", ms=8, mfc="none",
                        mec="C3", label="fit flagged (see peclet.csv status)")
            for r in det:
                ax.axhline(r[key], color="k", ls="--", lw=1.0, label=r"Pe = $\infty$ (exact map)")
            ax.set_xlabel(r"Péclet number Pe = $U\delta_0/D$ = $1/D$")
            ax.set_ylabel(lab)
            ax.legend(fontsize=7, frameon=False)
        ax = axes[2]
        n = np.arange(p + 1)
        cmap = plt.get_cmap("viridis")
        for i, (r, I) in enumerate(zip(rows, curves, strict=True)):
            if np.isfinite(r["Pe"]):   # viridis without its pale yellow end
                ax.plot(n, I, "-", lw=1.0, color=cmap(0.8 * i / max(len(fin) - 1, 1)),
                        label=f"Pe = {r['Pe']:g}")
            else:
                ax.plot(n, I, "k--", lw=1.0, label=r"Pe = $\infty$")
        ax.axhline(_volume_floor(tr), color="0.5", lw=0.7, ls=":",
                   label=r"floor $1/(M_r M^2)$")
        ax.set_xlabel("period $n$")
        ax.set_ylabel(r"intensity of segregation $\mathcal{I}$ (volume)")
        ax.set_xlim(0, p)
        plotting.integer_ticks(ax.xaxis)
        ax.legend(fontsize=7, frameon=False, ncol=2)
        fig.suptitle(_title(scene, f"Péclet sweep, {_n_tracers(scene)} tracers", f"0..{p}"),
                     fontsize=10)
        files += _save_fig(fig, tmp, "peclet", ("png",))
    return files, {"rows": rows}


def _run_exceptional_set(scene, step, eng, tmp):
    """The exceptional set of the PWI: the cutting lines E_N, their coverage Phi(N, d) with
    its Monte Carlo error, the line density Phi/d, and E_N on the Lambert disk."""
    import matplotlib.pyplot as plt

    from tumbler_ode import plotting
    from tumbler_ode.integrators import pwi

    s = scene.outputs["exceptional_set"]
    ns, ds, R = list(s["periods"]), [float(d) for d in s["thickness"]], s["rbar"]
    lines = pwi.cutting_lines(eng.protocol, max(ns), rbar=R, spacing=min(ds) / 4)
    c = pwi.coverage(eng.protocol, ns, ds, samples=s["samples"], lines=lines)
    eng.maps += step.maps
    np.savetxt(tmp / "exceptional_set.csv",
               np.column_stack([np.repeat(c.periods, len(ds)), np.tile(c.thickness, len(ns)),
                                c.phi.ravel(), c.se.ravel(),
                                (c.phi / c.thickness[None, :]).ravel()]),
               delimiter=",", header="N,d,phi,se,line_density", comments="",
               fmt=["%d", "%.10g", "%.10g", "%.10g", "%.10g"])
    density = (c.phi / c.thickness[None, :]).tolist()
    (tmp / "exceptional_set.json").write_text(json.dumps(dict(
        periods=ns, thickness=ds, phi=c.phi.tolist(), se=c.se.tolist(),
        line_density=density, samples=int(c.samples), rbar=R,
        line_samples=int(len(lines.points)), spacing=float(lines.spacing)), indent=1) + "\n")
    nf = s.get("figure_periods") or min(40, max(ns))
    fl = pwi.cutting_lines(eng.protocol, nf, rbar=R, spacing=min(1.5e-3 * R, 0.5 * R))
    X, Z = plotting.lambert_projection(fl.points, R)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11.5, 5.0), constrained_layout=True)
    sc = ax.scatter(X, Z, c=nf - 1 - fl.period, s=0.3, cmap="viridis_r", rasterized=True,
                    linewidths=0)
    fig.colorbar(sc, ax=ax, label="age of the line (periods)", shrink=0.85)
    rim = np.sqrt(2.0) * R
    t = np.linspace(0, 2 * np.pi, 400)
    ax.plot(rim * np.cos(t), rim * np.sin(t), "k-", lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("Lambert $X$ (equal area, seen from below)")
    ax.set_ylabel("Lambert $Z$")
    ax.set_title(f"cutting lines $E_{{{nf}}}$ on the shell $R$ = {R:g} "
                 f"({len(fl.points)} samples)", fontsize=9)
    for j, d in enumerate(ds):
        bx.errorbar(c.periods, c.phi[:, j], yerr=c.se[:, j], fmt="o-", ms=3, capsize=2,
                    label=f"d = {d:g}")
    bx.set_xscale("log")
    bx.set_xlabel("periods $N$")
    bx.set_ylabel(r"coverage $\Phi$ (area fraction within $d/2$ of $E_N$)")
    bx.set_ylim(0, 1.02)
    bx.legend(fontsize=7, frameon=False, title="line thickness", title_fontsize=7)
    bx.set_title(f"coverage of the exceptional set ({c.samples} Monte Carlo points, "
                 "±1 SE)", fontsize=9)
    fig.suptitle(_title(scene, "exceptional set", f"{nf} (figure), N up to {max(ns)}"),
                 fontsize=10)
    files = ["exceptional_set.csv", "exceptional_set.json"]
    files += _save_fig(fig, tmp, "exceptional_set", s["formats"])
    return files, {"phi_max_N": c.phi[-1].tolist(), "line_density_max_N": density[-1],
                   "line_samples": int(len(lines.points))}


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


# --------------------------------------------------------------------------------------
# Dynamics on the shell: periodic orbits, their continuation, manifolds
# --------------------------------------------------------------------------------------

#: `kind` of `[outputs.branch]` -> the stability classes (`classify_trace`) it takes.
_ORBIT_KINDS = {"elliptic": ("elliptic",),
                "hyperbolic": ("hyperbolic", "reflection-hyperbolic"),
                "any": ("elliptic", "hyperbolic", "reflection-hyperbolic", "parabolic")}
def _kind_style():
    from tumbler_ode import plotting

    return plotting.BRANCH_KIND_STYLE


def orbit_dict(o) -> dict:
    """A `PeriodicOrbit` as plain JSON data (`rotation_number` `None` unless elliptic)."""
    rot = None if np.isnan(o.rotation_number) else float(o.rotation_number)
    return dict(period=int(o.period), kind=str(o.kind), trace=float(o.trace),
                det=float(o.det), rotation_number=rot, residual=float(o.residual),
                margin=float(o.margin), points=np.asarray(o.points).tolist(),
                in_layer=[bool(v) for v in o.in_layer])


def _pick_orbit(scene, eng, out: str, kinds, seeds: int):
    """The `index`-th orbit of minimal period `period` with a class in `kinds` (from the
    shared search); a `SceneError`-like `ValueError` naming the key when there is none."""
    from tumbler_ode.scenes.schema import SceneError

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


def _disk_frame(ax, rbar, eps):
    """The rim (layer/bulk boundary) and the free surface `y = 0` on the Lambert disk."""
    rim = float(np.sqrt(2 * rbar * (rbar + float(shells.y_c(rbar, eps)))))
    a = np.linspace(0.0, 2 * np.pi, 361)
    ax.plot(rim * np.cos(a), rim * np.sin(a), "-", color="k", lw=1.0,
            label="layer/bulk boundary (rim)")
    out = np.sqrt(2.0) * rbar
    ax.plot(out * np.cos(a), out * np.sin(a), ":", color="0.4", lw=0.8,
            label="free surface y = 0 (layer cap outside the rim)")
    ax.set_aspect("equal")
    ax.set_xlim(-out * 1.04, out * 1.04)
    ax.set_ylim(-out * 1.04, out * 1.04)
    ax.set_xlabel("Lambert $X$ (bottom pole at the centre, seen from below)")
    ax.set_ylabel("Lambert $Z$")
    return rim


def _run_orbits(scene, step, eng, tmp):
    s, tr = scene.outputs["orbits"], scene.tracers
    rbar, eps = tr["rbar"], scene.eps_z
    orbs, reused = eng.orbit_search(s["max_period"], s["seeds"], s["iterations"], s["tol"])
    doc = dict(rbar=rbar, eps=eps, theta_z_deg=scene["protocol"]["theta_z_deg"],
               theta_x_deg=scene["protocol"]["theta_x_deg"], order=scene.order,
               max_period=s["max_period"], seeds=s["seeds"], iterations=s["iterations"],
               tol=s["tol"], orbits=[orbit_dict(o) for o in orbs])
    (tmp / "orbits.json").write_text(json.dumps(doc, indent=1) + "\n")
    with open(tmp / "orbits.csv", "w") as fh:
        fh.write("index,period,kind,trace,det,rotation_number,residual,margin,in_layer,x,y,z\n")
        for i, o in enumerate(orbs):
            x, y, z = o.points[0]
            rot = "" if np.isnan(o.rotation_number) else f"{o.rotation_number:.12g}"
            fh.write(f"{i},{o.period},{o.kind},{o.trace:.17g},{o.det:.17g},{rot},"
                     f"{o.residual:.3e},{o.margin:.6g},{int(np.sum(o.in_layer))},"
                     f"{x:.17g},{y:.17g},{z:.17g}\n")
    files = ["orbits.json", "orbits.csv"]
    eng.maps += step.maps
    if s["plot"]:
        import matplotlib.pyplot as plt

        from tumbler_ode import plotting

        fig, ax = plt.subplots(figsize=(7.6, 8.6), constrained_layout=True)
        if s["background"] == "poincare":
            seeds = plotting.poincare_seeds(rbar, eps, 16)
            it = np.asarray(exact.trajectory(np.asarray(seeds), eng.protocol, 300))
            X, Z = plotting.lambert_projection(it.reshape(-1, 3), rbar)
            ax.plot(X, Z, ".", color="0.75", ms=0.8, rasterized=True,
                    label="Poincaré section (16 seeds, 300 periods)")
        _disk_frame(ax, rbar, eps)
        seen = set()
        for i, o in enumerate(orbs):
            c, m = _kind_style().get(o.kind, ("k", "o"))
            X, Z = plotting.lambert_projection(o.points, rbar)
            lab = f"{o.kind}"
            ax.plot(X, Z, m, color=c, ms=9, mec="k", mew=0.8,
                    label=lab if lab not in seen else None)
            seen.add(lab)
            for j, (xx, zz) in enumerate(zip(X, Z, strict=True)):
                ax.annotate(f"#{i} k={o.period}" + (f" [{j}]" if o.period > 1 else ""),
                            (xx, zz), textcoords="offset points", xytext=(6, 5), fontsize=8)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2, fontsize=8,
                  frameon=False)
        ax.set_title(_title(scene, f"periodic orbits, periods 1..{s['max_period']}",
                            None).replace(": ", ":\n", 1), fontsize=10)
        files += _save_fig(fig, tmp, "orbits", ("png",))
    counts = {str(k): sum(o.period == k for o in orbs) for k in range(1, s["max_period"] + 1)}
    return files, {"orbits": len(orbs), "per_period": counts, "search_reused": reused,
                   "max_residual": max((float(o.residual) for o in orbs), default=None),
                   "kinds": [str(o.kind) for o in orbs], "traces": [float(o.trace) for o in orbs]}


def _user_value(parameter: str, v: float) -> float:
    """A parameter value in the user's units (degrees for the angles)."""
    return float(np.degrees(v)) if parameter.startswith("theta") else float(v)


def _run_branch(scene, step, eng, tmp):
    from tumbler_ode.analysis import continuation as co
    from tumbler_ode.scenes.schema import BRANCH_PARAMETERS, SceneError

    s, tr = scene.outputs["branch"], scene.tracers
    par, k = s["parameter"], s["period"]
    lib = BRANCH_PARAMETERS[par]
    o, n_match = _pick_orbit(scene, eng, "branch", _ORBIT_KINDS[s["kind"]], s["seeds"])
    stop = float(np.deg2rad(s["stop"])) if lib.startswith("theta") else float(s["stop"])
    try:
        b = co.continue_orbit(o.points[0], tr["rbar"], eng.protocol, k, lib, stop=stop,
                              step=s["step"], max_steps=s["max_steps"])
    except ValueError as e:
        raise SceneError(f"{scene.source}: [outputs.branch]: {e}") from None
    eng.maps += step.maps
    pv = np.array([_user_value(lib, v) for v in b.values])
    events = [dict(kind=e.kind, value=_user_value(lib, e.value),
                   trace=None if np.isnan(e.trace) else float(e.trace),
                   point=np.asarray(e.point).tolist(), smooth=bool(e.smooth))
              for e in b.events]
    with open(tmp / "branch.csv", "w") as fh:
        for e in events:
            fh.write(f"# event: {e['kind']}, {par} = {e['value']:.10g}, smooth = "
                     f"{e['smooth']}\n")
        fh.write(f"{par},trace,kind,residual,det,x,y,z\n")
        for i in range(len(pv)):
            fh.write(f"{pv[i]:.17g},{b.trace[i]:.17g},{b.kind[i]},{b.residual[i]:.3e},"
                     f"{b.det[i]:.17g}," + ",".join(f"{v:.17g}" for v in b.points[i]) + "\n")
    files = ["branch.csv"]
    if s["plot"]:
        files += _plot_branch(scene, b, pv, par, k, tmp)
    return files, {"start": orbit_dict(o), "matching_orbits": n_match, "points": len(pv),
                   "stopped": b.stopped, "parameter": par,
                   "range": [float(pv.min()), float(pv.max())],
                   "trace_range": [float(b.trace.min()), float(b.trace.max())],
                   "kinds": sorted(set(str(v) for v in b.kind)),
                   "max_residual": float(np.max(b.residual)), "events": events}


def _plot_branch(scene, b, pv, par, k, tmp) -> list[str]:
    import matplotlib.pyplot as plt

    from tumbler_ode import plotting

    fig, ax = plt.subplots(figsize=(8.0, 5.2), constrained_layout=True)
    plotting.plot_branch(ax, b, pv, k, lambda v: _user_value(b.parameter, v), ms=3.5)
    ax.set_xlabel({"rbar": r"shell $\bar R$", "eps": r"layer depth $\epsilon$",
                   "theta_z_deg": r"$\theta_z$ (deg)", "theta_x_deg": r"$\theta_x$ (deg)"}[par])
    ax.set_ylabel(f"trace of the Jacobian of $P^{{{k}}}$ on the shell")
    ax.legend(fontsize=8, loc="best", framealpha=0.9)
    ax.set_title(_title(scene, f"period-{k} orbit continued in {par}, start", None)
                 .replace(": ", ":\n", 1), fontsize=10)
    return _save_fig(fig, tmp, "branch", ("png",))


def _run_manifolds(scene, step, eng, tmp):
    from tumbler_ode.analysis import manifolds as mf

    s, tr = scene.outputs["manifolds"], scene.tracers
    rbar, k = tr["rbar"], s["period"]
    o, n_match = _pick_orbit(scene, eng, "manifolds", _ORBIT_KINDS["hyperbolic"], s["seeds"])
    p0 = o.points[0]
    br = {(kd, sd): mf.manifold(p0, rbar, eng.protocol, k, kd, sd, arclength=s["arclength"],
                                max_spacing=s["max_spacing"])
          for kd in ("unstable", "stable") for sd in (1, -1)}
    eng.maps += step.maps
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
    np.savez_compressed(tmp / "manifolds.npz", point=p0, trace=o.trace, period=k, rbar=rbar,
                        eps=scene.eps_z, homoclinic=H,
                        homoclinic_sides=np.array([(a, b) for a, b, _ in homs]).reshape(-1, 2),
                        **arrays)
    files = ["manifolds.npz"]
    if s["plot"]:
        files += _plot_manifolds(scene, br, o, homs, tmp)
    hp = [dict(unstable_side=su, stable_side=ss, point=h.point.tolist(), t_u=float(h.t_u),
               t_s=float(h.t_s), gap=float(h.gap), angle=float(h.angle),
               back_unstable=float(h.backward), back_stable=float(h.forward))
          for su, ss, h in homs]
    return files, {"point": orbit_dict(o), "matching_orbits": n_match,
                   "branches": {f"{kd} {sd:+d}": dict(points=len(m.points),
                                                       arclength=float(m.arclength),
                                                       eigenvalue=float(m.eigenvalue),
                                                       max_spacing=float(m.max_spacing),
                                                       unresolved=int(m.unresolved))
                                for (kd, sd), m in br.items()},
                   "homoclinic_points": hp}


def _plot_manifolds(scene, br, o, homs, tmp) -> list[str]:
    import matplotlib.pyplot as plt

    from tumbler_ode import plotting

    rbar, eps = scene.tracers["rbar"], scene.eps_z
    fig, ax = plt.subplots(figsize=(7.6, 8.6), constrained_layout=True)
    _disk_frame(ax, rbar, eps)
    colors = {"unstable": "tab:red", "stable": "tab:blue"}
    seen = set()
    for (kd, _sd), m in br.items():
        X, Z = plotting.lambert_projection(np.asarray(m.points), rbar)
        ax.plot(X, Z, "-", color=colors[kd], lw=1.1,
                label=f"{kd} manifold" if kd not in seen else None)
        seen.add(kd)
    X, Z = plotting.lambert_projection(o.points, rbar)
    ax.plot(X, Z, "X", color="k", ms=13, mec="w",
            label=f"period-{o.period} {o.kind} point, trace {o.trace:.3f}")
    if homs:
        hx, hz = plotting.lambert_projection(np.array([h.point for _, _, h in homs]), rbar)
        ax.plot(hx, hz, "*", color="magenta", ms=15, mec="k",
                label=f"homoclinic points ({len(homs)})")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2, fontsize=8,
              frameon=False)
    ax.set_title(_title(scene, "stable and unstable manifolds", None).replace(": ", ":\n", 1),
                 fontsize=10)
    return _save_fig(fig, tmp, "manifolds", ("png",))


_RUNNERS: dict[str, Callable] = {
    "intensity": _run_intensity,
    "pattern": _run_pattern,
    "poincare": _run_poincare,
    "trajectories": _run_trajectories,
    "ftle": _run_ftle,
    "comparison": _run_comparison,
    "peclet": _run_peclet,
    "exceptional_set": _run_exceptional_set,
    "orbits": _run_orbits,
    "branch": _run_branch,
    "manifolds": _run_manifolds,
}
