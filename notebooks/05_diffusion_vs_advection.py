# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Diffusion versus advection
#
# The kinematic model moves every tracer along closed orbits on its invariant shell; real
# grains in the flowing layer also collide and random-walk. The collisional diffusion of
# the granular-flow literature is Fickian, `dc/dt + v.grad c = div(D grad c)`, with `D` in
# the flowing layer and 0 in the bulk. `methods.Split` solves it by Strang splitting: exact
# advection by the closed form alternating with reflected Gaussian steps (a seeded random
# stream: the same seed gives bitwise the same numbers). The diffrax `SDE` integrates the
# same motion with a Brownian tree and is its cross-check (and thousands of times slower).
#
# Their competition is the **Péclet number** `Pe = U delta_0 / D`, with the layer depth at
# the centre `delta_0 = eps` and the free-surface speed there `U = 1/eps` (lengths in tumbler
# radii, time in 1/omega): `Pe = 1/D`. `Pe = inf` is the deterministic exact map.
#
# Diffusing tracers leave their shell. `tumbler_ode.analysis.band` measures them where the
# paper measures mixing: the paper's tracers are seeded on shell `Rbar`, each tracer is
# binned in the equal-area bins of the shell it is on now while its label lies in the band
# `Rbar +- w`, and tracers outside the band are counted as left out, period by period.
# `TUMBLER_QUICK=1` shrinks the sizes.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import tumbler_ode  # noqa: F401  (float64)
from tumbler_ode import Protocol, exact
from tumbler_ode.analysis import band
from tumbler_ode.core import shells
from tumbler_ode.methods import Split

QUICK = os.environ.get("TUMBLER_QUICK") == "1"

# --- parameters -------------------------------------------------------------------
EPS, RBAR, WIDTH = 0.15, 0.7, 0.05
PROTOCOLS = {"islands (90°, 90°)": (90.0, 90.0), "no islands (45°, 65°)": (45.0, 65.0)}
PERIODS = 6 if QUICK else 40
PECLET = (1e2, 1e4) if QUICK else (1e2, 1e3, 1e4, 1e5, 1e6)
N, M = (6, 3) if QUICK else (14, 6)          # bins per direction, tracers per bin and direction
METHOD = Split(where="layer", dt=0.05, seed=1)  # D is set per Pe by the sweep
print(len(shells.seed_tracers(RBAR, EPS, N, M)[0]), "tracers on shell", RBAR)

# %% [markdown]
# ## I(n) in the band at several Péclet numbers
#
# `band.peclet_sweep` runs the method once per Pe (`D = 1/Pe`, the same seed) and the
# exact map on the same tracers (`Pe = inf`), and fits `tau` and `bias` to every curve. The
# same numbers come from `tumbler-ode peclet ...` and from a scene with `[outputs.peclet]`
# and shell tracers (`scenes/peclet_band_islands.toml`).

# %%
sweeps = {}
for name, (tz, tx) in PROTOCOLS.items():
    sweeps[name] = band.peclet_sweep(RBAR, Protocol.symmetric_deg(EPS, tz, tx), PERIODS,
                                     PECLET, method=METHOD, width=WIDTH, N=N, M=M)

fig, axs = plt.subplots(1, 2, figsize=(12, 4.5), sharey=True)
for ax, (name, sw) in zip(axs, sweeps.items(), strict=True):
    for pe, c in zip(sw.pe, sw.curves, strict=True):
        label = "Pe = ∞ (exact map)" if np.isinf(pe) else f"Pe = {pe:.0e}"
        line, = ax.semilogy(c.I, "-", label=label)
        ax.semilogy(c.floor, ":", color=line.get_color())
    ax.set_title(f"{name}, R̄ = {RBAR:g} ± {WIDTH:g}, ε = {EPS:g}")
    ax.set_xlabel("period n")
axs[0].set_ylabel("I(n) in the band (dotted: random floor)")
axs[0].legend(fontsize=8)
plt.show()

for name, sw in sweeps.items():
    print(name)
    for r in sw.rows():
        print(f"  Pe = {r['Pe']:<8g} tau = {r['tau']:<8.3g} bias = {r['bias']:<8.3g} "
              f"({r['status']}); outside the band at the end: {r['outside_last']}")

# %% [markdown]
# ## Tracers leave their shells
#
# The exact map keeps every tracer's label `Rbar` (to rounding). Diffusion in the layer
# spreads the labels: a kick in the layer moves a tracer across shells in proportion to
# `(y + delta)/eps`, so even `Pe = 1e4` moves labels by a few hundredths per period. The
# band's left-out count is what the curves above lose.

# %%
protocol = Protocol.symmetric_deg(EPS, *PROTOCOLS["islands (90°, 90°)"])
start, _ = shells.seed_tracers(RBAR, EPS, N, M)
fig, ax = plt.subplots(figsize=(7, 4))
det = np.asarray(exact.period_map(start, protocol, PERIODS))
ax.hist(np.asarray(shells.shell_label(det, EPS)), bins=60, range=(EPS, 1.0),
        histtype="step", label="Pe = ∞ (exact map)")
for pe in PECLET:
    q = METHOD.with_diffusion(1.0 / pe).period_map(start, protocol, PERIODS).points
    ax.hist(np.asarray(shells.shell_label(q, EPS)), bins=60, range=(EPS, 1.0),
            histtype="step", label=f"Pe = {pe:.0e}")
ax.axvspan(RBAR - WIDTH, RBAR + WIDTH, color="0.9", zorder=0, label="the band")
ax.set_xlabel(f"shell label after n = {PERIODS} periods (seeded on R̄ = {RBAR:g})")
ax.set_ylabel("tracers")
ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# Reading: with islands the deterministic curve stays high (the islands keep their
# colour), without islands it falls to the floor. Diffusion lets tracers cross the
# kinematic barriers, but in this model it also carries them off the shell quickly: at
# `Pe <= 1e4` most tracers leave a band of `+-0.05` within a few periods, so the band's
# bins empty and the random floor (dotted) rises; read `I(n)` against it.
# `validation/fig_peclet_band.py` draws the paper-size sweep (19,600 tracers) as a figure
# for a talk.
