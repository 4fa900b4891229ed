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
# The kinematic model moves every tracer along closed orbits; real grains in the flowing
# layer also collide and random-walk. `tumbler_ode.effects.diffusion` adds isotropic
# Brownian motion of coefficient `D` (in the flowing layer only, or everywhere) and
# integrates the SDE with diffrax (a seeded `VirtualBrownianTree`: the same key gives the
# same numbers; crossings of the layer boundary located; tracers reflected at the wall and
# at the free surface).
#
# Their competition is the **Péclet number** `Pe = U delta_0 / D`, with the layer depth at
# the centre `delta_0 = eps` and the free-surface speed there `U = 1/eps` (lengths in tumbler
# radii, time in 1/omega): `Pe = 1/D`. `Pe = inf` is the deterministic exact map.
#
# Diffusing tracers leave their invariant shells, so mixing is measured in the **volume**
# (`tumbler_ode.analysis.volume`: equal-volume bins). `TUMBLER_QUICK=1` shrinks the sizes.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import tumbler_ode  # noqa: F401  (float64)
from tumbler_ode import Protocol, exact
from tumbler_ode.analysis import mixing, volume
from tumbler_ode.effects import diffusion

QUICK = os.environ.get("TUMBLER_QUICK") == "1"

# --- parameters -------------------------------------------------------------------
THETA_Z_DEG, THETA_X_DEG, EPS = 45.0, 65.0, 0.15   # Fig. 2(b) of the paper
PERIODS = 5 if QUICK else 30
PECLET = (1e2, 1e4) if QUICK else (1e2, 1e3, 1e4, 1e5)
K, N, M, MR = (2, 6, 2, 1) if QUICK else (4, 10, 2, 2)  # volume bins and tracers per bin
DT = 0.02 if QUICK else 0.01                       # SDE step (radians of rotation)

protocol = Protocol.symmetric_deg(EPS, THETA_Z_DEG, THETA_X_DEG)
pts, gray, _ = volume.seed_volume_tracers(EPS, EPS, K, N, M, MR)
print(protocol, "|", len(pts), "volume tracers")

# %% [markdown]
# ## I(n) at several Péclet numbers
#
# The deterministic curve comes from the exact map on the same tracers; each diffusive
# curve is one SDE run with diffusion in the layer (`D = 1/Pe`).

# %%
curves = {}
traj = np.asarray(exact.trajectory(pts, protocol, PERIODS))
curves[np.inf] = diffusion.intensity_from_trajectory(traj, gray, protocol, K=K, N=N)[0]
for pe in PECLET:
    r = diffusion.trajectory(pts, protocol, PERIODS, D=diffusion.diffusivity(pe),
                             where="layer", key=1, dt=DT)
    assert r.outside.sum() == 0          # no tracer ever left the half ball
    curves[pe] = diffusion.intensity_from_trajectory(r.points, gray, protocol, K=K, N=N)[0]

fig, ax = plt.subplots(figsize=(7, 4.5))
for pe, I in curves.items():
    f = mixing.fit_tau_bias(I)
    label = "Pe = ∞ (exact map)" if np.isinf(pe) else f"Pe = {pe:.0e}"
    ax.plot(np.arange(PERIODS + 1), I, "o-", ms=3,
            label=f"{label}: τ = {f.tau:.3g}, bias = {f.bias:.3g}")
ax.set_xlabel("period n")
ax.set_ylabel("I(n) (volume measure)")
ax.set_yscale("log")
ax.set_title(f"θz = {THETA_Z_DEG:g}°, θx = {THETA_X_DEG:g}°, ε = {EPS:g}, {len(pts)} "
             "tracers, diffusion in the layer")
ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# ## Tracers leave their shells
#
# With equal layer depths the exact map keeps every tracer on its shell (its label
# `Rbar` is invariant). Diffusion spreads the labels: here the distance from the centre of
# tracers started on one sphere `|p| = 0.6` (the volume tracers' directions, so that the
# SDE runs below reuse the compilation above), after the periods above.

# %%
start = 0.6 * pts / np.linalg.norm(pts, axis=1, keepdims=True)
fig, ax = plt.subplots(figsize=(7, 4))
det = np.asarray(exact.period_map(start, protocol, PERIODS))
ax.hist(np.linalg.norm(det, axis=1), bins=40, range=(0.3, 0.9), histtype="step",
        label="Pe = ∞ (exact map)")
for pe in PECLET:
    r = diffusion.trajectory(start, protocol, PERIODS, D=diffusion.diffusivity(pe),
                             where="layer", key=2, dt=DT)
    ax.hist(np.linalg.norm(r.points[-1], axis=1), bins=40, range=(0.3, 0.9), histtype="step",
            label=f"Pe = {pe:.0e}")
ax.set_xlabel("|p| after the run (started at |p| = 0.6)")
ax.set_ylabel("tracers")
ax.set_title(f"shell labels spread by diffusion, n = {PERIODS} periods")
ax.legend(fontsize=8)
plt.show()

# %% [markdown]
# Reading: at `Pe = 1e4` and above, diffusion barely changes I(n) over these periods (the
# validation, `validation/val_diffusion.py`, shows that `D -> 0` recovers the
# deterministic curve within the tracer-count noise); at `Pe = 1e2` the barriers of the
# kinematic flow are crossed and the bias falls. The cost: one SDE step per `dt` of
# rotation with a Brownian tree behind it, thousands of times the exact map's cost per
# tracer-period (`validation/bench_diffusion.py`).
