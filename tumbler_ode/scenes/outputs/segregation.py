"""`[outputs.segregation]`: size segregation (the `[segregation]` effect) on the scene's
tracers: the segregation index and the profiles against depth and shell label.
"""

from __future__ import annotations

import json
from typing import final

import numpy as np

from tumbler_ode.core import shells
from tumbler_ode.effects import segregation
from tumbler_ode.methods import Segregation
from tumbler_ode.scenes.outputs.base import Output, scene_title
from tumbler_ode.scenes.scene import Scene, grid_points, tracer_points


def segregation_method(scene: Scene):
    """The scene's `[segregation]` table as a `methods.Segregation`."""
    s = scene.data["segregation"]
    return Segregation(S=float(s["S"]), D=float(s["D"]),
                       fractions=tuple(float(v) for v in s["fractions"]),
                       cells=tuple(int(v) for v in s["cells"]),
                       dilute=None if s["dilute"] == "none" else s["dilute"],
                       dt=float(s["dt"]), seed=int(s["seed"]))


def _segregation_figure(ns, index, floor, depth, shell_edges, shell, title: str):
    import matplotlib.pyplot as plt  # heavy: matplotlib, imported only when a figure is drawn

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
    import matplotlib.pyplot as plt  # heavy: matplotlib, imported only when a figure is drawn

    from tumbler_ode import plotting  # heavy: matplotlib, imported only when a figure is drawn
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

    def check(self, d, g):
        """`periods` (the base); the flowing layer, tracers uniform in volume (`points` or
        `grid`), and a `[segregation]` table the effect accepts."""
        d = super().check(d, g)
        if not d["effects"]["flowing_layer"] or g.pwi:
            g.err("[outputs.segregation]", "needs the flowing layer (segregation acts in it)")
        kind = d["tracers"]["kind"]
        if kind not in ("points", "grid"):
            g.err("[tracers] kind", f"[outputs.segregation] needs tracers that fill the "
                  f"volume uniformly ('grid' or 'points'), got {kind!r}")
        s = d["segregation"]
        dil = None if s["dilute"] == "none" else s["dilute"]
        try:
            segregation.check_segregation(s["S"], s["D"], s["fractions"], s["cells"], dil)
            tr = d["tracers"]
            n = len(tr["points"]) if kind == "points" else len(grid_points(tr["n"],
                                                                            tr["r_max"]))
            if s["S"] > 0 and dil is None:
                for e in {d["tumbler"]["eps_z"], d["tumbler"]["eps_x"]}:
                    segregation.check_grid(s["cells"], n, e)
        except ValueError as e:
            g.err("[segregation]", str(e))
        return d

    def plan(self, scene, ctx):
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
        s = self.spec(scene)
        m = segregation_method(scene)
        pts, _ = tracer_points(scene)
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
                                      scene_title(scene, f"segregation Pe_s = {r.peclet[0]:.3g}",
                                             step.periods))
            fig.savefig(step.path(tmp, "segregation.png"), dpi=110)
            # heavy: matplotlib, imported only when a figure is drawn
            import matplotlib.pyplot as plt

            plt.close(fig)
            fig = _segregation_patterns_figure(
                r.points[-1], r.species, float(eng.protocol.eps_z),
                scene_title(scene, f"segregation patterns, Pe_s = {r.peclet[0]:.3g}", step.periods))
            fig.savefig(step.path(tmp, "segregation_patterns.png"), dpi=110)
            plt.close(fig)
        return {"index_first": index[0], "index_last": index[-1],
                "peclet_s": list(r.peclet), "outside": out["outside"]}
