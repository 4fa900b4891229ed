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
# # Quick start: one trajectory, exact versus integrated
#
# The half-full blinking spherical tumbler: each period rotates the granular material
# about the z-axis by `theta_z`, then about the x-axis by `theta_x`. Inside each
# cross-section the flow is a solid-body rotation in the bulk and a fast cascade down a thin
# flowing layer of depth `delta = eps * sqrt(1 - x^2 - z^2)` at the free surface `y = 0`.
#
# `tumbler_ode.core.exact` maps points with the closed-form solution;
# `tumbler_ode.integrators.diffrax_ivp`
# integrates the same piecewise velocity field with diffrax, locating each layer/bulk
# crossing as an event. Here we follow one particle with both.
#
# Set `TUMBLER_QUICK=1` in the environment for a small, fast run (CI does).

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import tumbler_ode  # enables float64 in JAX
from tumbler_ode import Protocol
from tumbler_ode.core import exact, model
from tumbler_ode.integrators import diffrax_ivp as integrate

QUICK = os.environ.get("TUMBLER_QUICK") == "1"

EPS = 0.15  # layer depth of both rotations
THETA_Z_DEG, THETA_X_DEG = 45.0, 65.0  # the protocol of the paper's Fig. 2(b)
PERIODS = 6 if QUICK else 40
POINT = np.array([0.35, -0.55, 0.25])  # a point of the half ball: |p| <= 1, y <= 0
SOLVER, RTOL, ATOL = "tsit5", 1e-10, 1e-12

tz, tx = np.deg2rad(THETA_Z_DEG), np.deg2rad(THETA_X_DEG)
print("tumbler_ode", tumbler_ode.__version__, "| in flowing layer of the z-rotation:",
      bool(model.in_layer(POINT, "z", EPS)))

# %% [markdown]
# ## The exact stroboscopic trajectory
# `exact.trajectory` returns the point after each whole period (index 0 is the start).

# %%
traj_exact = np.asarray(exact.trajectory(POINT[None], Protocol(EPS, EPS, tz, tx), PERIODS))[:, 0]
traj_exact[:3]

# %% [markdown]
# ## The integrated trajectory
# One period at a time with `integrate.period_map_with_stats`, which also reports the
# located crossings and the cost. The first call compiles (a few seconds); changing `eps`,
# the angles or the tolerances later does not recompile.

# %%
traj_int = [POINT]
crossings, nfev = 0, 0
for _ in range(PERIODS):
    r = integrate.period_map_with_stats(traj_int[-1][None], Protocol(EPS, EPS, tz, tx), 1,
                                        solver=SOLVER, rtol=RTOL, atol=ATOL)
    traj_int.append(r.points[0])
    crossings += int(r.crossings[0])
    nfev += int(r.nfev[0])
traj_int = np.array(traj_int)
err = np.linalg.norm(traj_int - traj_exact, axis=-1)
print(f"{crossings} layer/bulk crossings located, {nfev} RHS evaluations")
print(f"error after 1 period: {err[1]:.2e}; after {PERIODS}: {err[-1]:.2e}")

# %% [markdown]
# ## Plotted
# Left: the trajectory seen from below (x, z). Right: the distance between the two
# answers. In chaotic protocols it grows exponentially with the period count, starting
# from the integrator's tolerance: pointwise agreement is lost, statistics are not.

# %%
fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(9, 3.8), constrained_layout=True)
ax0.plot(traj_exact[:, 0], traj_exact[:, 2], "o-", ms=3, lw=0.6, label="exact")
ax0.plot(traj_int[:, 0], traj_int[:, 2], "x", ms=5, label=f"diffrax {SOLVER}")
t = np.linspace(0, 2 * np.pi, 200)
ax0.plot(np.cos(t), np.sin(t), color="0.6", lw=0.6)
ax0.set_aspect("equal")
ax0.set_xlabel("x")
ax0.set_ylabel("z")
ax0.legend(fontsize=8)
ax1.semilogy(np.arange(1, PERIODS + 1), np.maximum(err[1:], 1e-17), "o-", ms=3)
ax1.set_xlabel("period n")
ax1.set_ylabel("|integrated - exact|")
plt.show()

# %% [markdown]
# ## The same experiment as a scene
# Scenes (`docs/SCENES.md`) describe an experiment in a TOML file; the planner computes only
# what the outputs ask for. `scenes/exact_vs_diffrax.toml` is this comparison on a lattice
# of points; here is its plan (nothing is computed).

# %%
from pathlib import Path

from tumbler_ode import scenes

root = Path.cwd() if (Path.cwd() / "scenes").is_dir() else Path.cwd().parent
scene = scenes.load_scene(root / "scenes" / "exact_vs_diffrax.toml")
print(scenes.format_plan(scene, scenes.plan_scene(scene)))
