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
# # Exploring study results
#
# The paper's parametric study fits `tau` and `bias` for every protocol
# `(theta_z, theta_x)` and shell `Rbar`. Here a small sweep is run in this notebook with
# `tumbler_ode.study` (in process, into a temporary zarr store), then explored: the
# tau-bias scatterplot with the paper's colour code `(R, G, B) = (theta_z/2pi, theta_x/2pi,
# Rbar)`, the outliers, and their mixing patterns.
#
# For the full study use `tumbler-ode study STORE` and point `STORE` below at it.
# `TUMBLER_QUICK=1` shrinks the sweep (CI).

# %%
import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import tumbler_ode  # noqa: F401  (float64)
from tumbler_ode import plotting, study
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.study import plots as study_plots

QUICK = os.environ.get("TUMBLER_QUICK") == "1"

EPS = [0.15]
THETAS = [30.0, 180.0, 330.0] if QUICK else list(study.theta_grid(5.0, 50.0, 355.0))
SHELLS = 2 if QUICK else 4
PERIODS = 40 if QUICK else 200
N, M = (6, 4) if QUICK else (14, 10)
STORE = None  # a finished study store, or None: run the small sweep below

# %%
if STORE is None:
    STORE = Path(tempfile.mkdtemp()) / "sweep.zarr"
    params = study.study_params(eps=EPS, theta_z_deg=THETAS, n_shells=SHELLS,
                                periods=PERIODS, N=N, M=M)
    summary = study.run_study(STORE, params, scheduler="none", progress=False)
    print(summary)

# %%
df = study_plots.study_table(STORE)
print(f"{len(df)} runs")
df.head()

# %% [markdown]
# ## The tau-bias scatterplot

# %%
fig, ax = plt.subplots(figsize=(5.5, 4.2), constrained_layout=True)
colours = np.column_stack([df.theta_z_deg / 360, df.theta_x_deg / 360, df.rbar])
ax.scatter(df.tau, df.bias, c=np.clip(colours, 0, 1), s=25, edgecolors="k", linewidths=0.3)
ax.set_xscale("log")
ax.set_xlabel(r"$\tau$ (periods)")
ax.set_ylabel("bias")
plt.show()

# %% [markdown]
# ## Outliers
# The least mixed run (largest bias), the slowest (largest tau among fits that resolve
# the decay), and the worst fit (smallest R^2).

# %%
ok = df[df.fit_status.isin(["ok", "instant", "poor_fit"])]
picks = {
    "largest bias": df.bias.idxmax(),
    "largest tau": (ok if len(ok) else df).tau.idxmax(),
    "worst fit": df.r2.idxmin(),
}
df.loc[list(picks.values()), ["theta_z_deg", "theta_x_deg", "rbar", "tau", "bias", "r2",
                              "fit_status"]]

# %% [markdown]
# ## Their patterns

# %%
fig, axs = plt.subplots(1, len(picks), figsize=(4 * len(picks), 4), constrained_layout=True)
for ax, (what, i) in zip(np.atleast_1d(axs), picks.items(), strict=True):
    r = df.loc[i]
    protocol = Protocol.symmetric_deg(r.eps, r.theta_z_deg, r.theta_x_deg)
    pts, gray = plotting.mixing_pattern(r.rbar, protocol, min(PERIODS, 100), N=N, M=2 * M)
    plotting.plot_pattern(ax, pts, gray, r.rbar, r.eps,
                          title=f"{what}: ({r.theta_z_deg:g}, {r.theta_x_deg:g}, "
                                f"{r.rbar:.2f})\nbias {r.bias:.2f}, tau {r.tau:.3g}")
plt.show()
