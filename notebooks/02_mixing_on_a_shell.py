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
# # Mixing on an invariant shell
#
# With equal layer depths (`eps_z == eps_x == eps`) every particle stays on a shell
# labelled `Rbar`. On the bulk part of a shell we seed the paper's tracers (gray where
# `x >= 0`), advect them with the exact map, and measure the intensity of segregation
# `I(n)` in `N x N` equal-area bins; `I(n) ~ (I(0) - bias) exp(-n/tau) + bias` is fitted.
#
# Change the parameters in the next cell. `TUMBLER_QUICK=1` shrinks the sizes (CI).

# %%
import os

import matplotlib.pyplot as plt

import tumbler_ode  # noqa: F401  (float64)
from tumbler_ode import Protocol, plotting
from tumbler_ode.analysis import mixing

QUICK = os.environ.get("TUMBLER_QUICK") == "1"

# --- parameters -------------------------------------------------------------------
THETA_Z_DEG, THETA_X_DEG = 45.0, 65.0  # Fig. 2(b) of the paper
RBAR, EPS = 0.5, 0.15
PERIODS = 30 if QUICK else 200  # p, the fit window
N, M = (6, 4) if QUICK else (14, 10)  # bins per direction, tracers per bin and direction
PATTERN_PERIODS, PATTERN_M = (10, 8) if QUICK else (100, 40)
POINCARE_SEEDS, POINCARE_PERIODS = (8, 100) if QUICK else (16, 1000)
# ----------------------------------------------------------------------------------

PROTOCOL = Protocol.symmetric_deg(EPS, THETA_Z_DEG, THETA_X_DEG)  # radians inside

# %% [markdown]
# ## Mixing pattern
# The tracers after `PATTERN_PERIODS` periods, in the Lambert equal-area view of the
# shell's bulk zone from below (tracers in the flowing layer are not drawn).

# %%
pts, gray = plotting.mixing_pattern(RBAR, PROTOCOL, PATTERN_PERIODS, N,
                                    PATTERN_M)
fig, ax = plt.subplots(figsize=(4.5, 4.5), constrained_layout=True)
left = plotting.plot_pattern(ax, pts, gray, RBAR, EPS, title=f"after {PATTERN_PERIODS} periods")
plt.show()
print(f"{len(pts)} tracers, {left} in the flowing layer")

# %% [markdown]
# ## Poincare section
# Stroboscopic iterates of a few seeds: islands of regular motion show up as closed curves,
# chaotic regions as clouds.

# %%
it = plotting.poincare_section(RBAR, PROTOCOL, POINCARE_PERIODS,
                               POINCARE_SEEDS)
fig, ax = plt.subplots(figsize=(4.5, 4.5), constrained_layout=True)
plotting.plot_poincare(ax, it, RBAR, EPS, title=f"{POINCARE_SEEDS} seeds")
plt.show()

# %% [markdown]
# ## Intensity of segregation and its fit
# `mixing.intensity_curve` streams over the periods (only `I(n)` is kept). The noise floor
# of a random mixture is about `1/M^2`.

# %%
curve = mixing.intensity_curve(RBAR, PROTOCOL, periods=PERIODS, N=N, M=M)
fit = mixing.fit_tau_bias(curve.I)
fig, ax = plt.subplots(figsize=(5.5, 3.8), constrained_layout=True)
plotting.plot_intensity(ax, curve.I, fit, M=M)
plt.show()
print(f"I(0) = {curve.I[0]:.3f}, tau = {fit.tau:.3g}, bias = {fit.bias:.3f}, "
      f"R^2 = {fit.r2:.3f}, status: {fit.status}")
assert curve.I[0] == 1.0 or N % 2  # even N: the segregated start has I(0) = 1
