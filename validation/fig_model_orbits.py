"""Figure of the model: orbits of one rotation in a cross-section (for docs/MODEL.md).

Draws, in the cross-section `z = 0` (`L = 1`) of the rotation about `z`, the half disc, the
layer boundary `y = -delta`, and a family of closed orbits (a bulk circle joined to a
flowing-layer streamline), for the paper's layer depth `eps = 0.15` and for an exaggerated
`eps = 0.4` that shows the geometry. The orbits are traced with the exact map
(`exact.rotate` over one orbit period), not drawn from separate formulas, so the figure
shows what the code computes; the part of each orbit in the flowing layer is coloured by
`model.in_layer`.

Writes `OUT/model_orbits.png` (and `.pdf`); the committed copy is
`docs/figures/model_orbits.png`. Usage: `python validation/fig_model_orbits.py [--out DIR]`
(a few seconds; default `--out`: `docs/figures/`); in code, `run(mode, out)` (both modes
draw the same figure).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import harness as V  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import tumbler_ode  # noqa: E402,F401  (float64)
from tumbler_ode.core import (
    exact,  # noqa: E402
    model,  # noqa: E402
)

BULK = "#1f4e9c"    # bulk arcs
LAYER = "#d1495b"   # flowing-layer streamlines
BOUND = "#222222"   # y = -delta


def orbit_curve(r: float, eps: float, n: int = 1500) -> tuple[np.ndarray, np.ndarray]:
    """Points of the orbit with layer label `r` in the plane `z = 0`, traced with the exact
    map from its layer entry `(-r, -delta(r))` over one orbit period, and their region."""
    d = eps * np.sqrt(max(1.0 - r * r, 0.0))
    p0 = np.array([[-r, -d, 0.0]])
    T = float(np.asarray(exact.orbit(p0, "z", eps).period)[0])
    thetas = np.linspace(0.0, T, n)
    pts = np.asarray(exact.rotate(np.repeat(p0, n, axis=0), "z", eps, thetas))
    layer = np.asarray(model.in_layer(pts, "z", eps))
    return pts, layer


def draw_segments(ax, pts, layer):
    """Draw an orbit, bulk and layer parts in their colours (split where the region changes)."""
    cut = np.flatnonzero(np.diff(layer.astype(int))) + 1
    for idx in np.split(np.arange(len(pts)), cut):
        if len(idx) < 2:
            continue
        sl = np.r_[idx, idx[-1] + 1] if idx[-1] + 1 < len(pts) else idx
        ax.plot(pts[sl, 0], pts[sl, 1], color=LAYER if layer[idx[0]] else BULK, lw=1.6)


def arrow(ax, pts, k, color):
    """An arrow along the orbit at sample `k` (direction of motion)."""
    a, b = pts[k], pts[min(k + 3, len(pts) - 1)]
    ax.annotate("", xy=(b[0], b[1]), xytext=(a[0], a[1]),
                arrowprops=dict(arrowstyle="-|>", color=color, lw=1.4, mutation_scale=16))


def panel(ax, eps: float, labels: list[float], annotate: bool):
    u = np.linspace(-1.0, 1.0, 801)
    th = np.linspace(np.pi, 2 * np.pi, 400)
    ax.fill_between(np.cos(th), np.sin(th), 0.0, color="#eef1f6", zorder=0)
    ax.plot(np.cos(th), np.sin(th), color="0.3", lw=1.2)          # wall
    ax.plot([-1, 1], [0, 0], color="0.3", lw=1.2)                  # free surface
    dlt = eps * np.sqrt(1.0 - u * u)
    ax.fill_between(u, -dlt, 0.0, color=LAYER, alpha=0.10, lw=0)
    ax.plot(u, -dlt, color=BOUND, lw=1.2, ls="--")
    for r in labels:
        pts, layer = orbit_curve(r, eps)
        draw_segments(ax, pts, layer)
        bulk_idx = np.flatnonzero(~layer)
        if len(bulk_idx):
            arrow(ax, pts, int(bulk_idx[len(bulk_idx) // 2]), BULK)
        lay_idx = np.flatnonzero(layer)
        if len(lay_idx) > 4 and r > 0.25:
            arrow(ax, pts, int(lay_idx[len(lay_idx) // 2]), LAYER)
    ax.plot([0], [-eps], "o", color="k", ms=4)
    ax.set_aspect("equal")
    ax.set_xlim(-1.08, 1.08)
    ax.set_ylim(-1.08, 0.16 if annotate else 0.1)
    ax.set_xlabel("x  (streamwise)", fontsize=13)
    ax.set_ylabel("y  (vertical)", fontsize=13)
    ax.tick_params(labelsize=11)
    ax.set_title(f"eps = {eps:g}" + ("  (the paper's typical layer)" if eps == 0.15
                                     else "  (exaggerated to show the layer)"), fontsize=14)
    if annotate:
        rr = labels[-2]
        dr = eps * np.sqrt(1 - rr * rr)
        ax.annotate("layer entry\n(-r, -delta(r))", xy=(-rr, -dr), xytext=(-0.98, -0.55),
                    fontsize=11, arrowprops=dict(arrowstyle="->", color="0.3"))
        ax.annotate("layer exit\n(r, -delta(r))", xy=(rr, -dr), xytext=(0.55, -0.55),
                    fontsize=11, arrowprops=dict(arrowstyle="->", color="0.3"))
        ax.annotate("orbit centre\n(0, -eps L)", xy=(0, -eps), xytext=(-1.05, -1.02),
                    fontsize=11, arrowprops=dict(arrowstyle="->", color="0.3"))
        ax.annotate("y = -delta", xy=(0.45, -eps * np.sqrt(1 - 0.45**2)), xytext=(0.3, 0.065),
                    fontsize=11, arrowprops=dict(arrowstyle="->", color="0.3"))


def run(mode: str, out: Path) -> dict:
    """Draw the figure into `out`; **returns** `{"figures": [png, pdf]}`."""
    V.check_mode(mode)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig, axs = plt.subplots(1, 2, figsize=(14, 5.6), constrained_layout=True)
    panel(axs[0], 0.15, [0.2, 0.4, 0.6, 0.8, 0.95], annotate=False)
    panel(axs[1], 0.4, [0.2, 0.4, 0.6, 0.8, 0.95], annotate=True)
    handles = [
        plt.Line2D([], [], color=BULK, lw=2, label="bulk: solid-body rotation (circle)"),
        plt.Line2D([], [], color=LAYER, lw=2, label="flowing layer: streamline, time eps*pi"),
        plt.Line2D([], [], color=BOUND, lw=1.2, ls="--", label="layer boundary y = -delta"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=12, frameon=False,
               bbox_to_anchor=(0.5, -0.08))
    fig.suptitle("Closed orbits of one rotation about z in the cross-section z = 0 (L = 1), "
                 "traced with the exact map", fontsize=15)
    paths = [out / f"model_orbits.{ext}" for ext in ("png", "pdf")]
    for path in paths:
        fig.savefig(path, dpi=300 if path.suffix == ".png" else None, bbox_inches="tight")
    plt.close(fig)
    print(f"wrote {paths[0]}")
    return dict(figures=[str(p) for p in paths])


def main(argv=None) -> int:
    """`python validation/fig_model_orbits.py [--out DIR]`"""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 argument_default=argparse.SUPPRESS)
    mode, out, _ = V.script_args(ap, argv, out_kind="docs-figures")
    run(mode, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
