# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Periodic orbits, continuation, manifolds and islands
#
# Why does the (90°, 90°) protocol mix worst on the shell `Rbar ≈ 0.70-0.75`? The exact
# period map on an invariant shell is differentiable (JAX), so we can do what the tools of
# chaotic advection do, with exact Jacobians:
#
# 1. find the periodic orbits of period 1..k by a targeted search
#    (`periodic_orbits.periodic_orbits`: Schmelcher-Diakonos stabilisation transforms);
# 2. follow an orbit as `Rbar` changes (`continuation.continue_orbit`, pseudo-arclength),
#    watching its trace: `|trace| < 2` elliptic (an island around it), `> 2` hyperbolic;
# 3. grow the stable and unstable manifolds of a hyperbolic point
#    (`manifolds.manifold`) and locate a homoclinic point (`manifolds.homoclinic_points`);
# 4. measure the island around the elliptic orbit from an FTLE field
#    (`ftle.ftle_field`, `islands.orbit_island`: the regular cells winding about the
#    orbit) beside the bias.
#
# Set `TUMBLER_QUICK=1` in the environment for a small, fast run (CI does).

# %%
import os

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import tumbler_ode  # noqa: F401  (enables float64 in JAX)
from tumbler_ode import Protocol
from tumbler_ode.analysis import continuation, ftle, islands, manifolds, mixing, periodic_orbits
from tumbler_ode.core import exact, shells

QUICK = os.environ.get("TUMBLER_QUICK") == "1"

EPS = 0.15
PROTOCOL = Protocol.symmetric_deg(EPS, 90.0, 90.0)
RBAR = 0.7
MAX_PERIOD = 2 if QUICK else 6
RBARS = np.round(np.arange(0.5, 0.951, 0.15 if QUICK else 0.05), 3)
ARCLENGTH = 1.5 if QUICK else 4.0

# %% [markdown]
# ## Periodic orbits on one shell
# Each orbit is listed once, with its residual `|P^k(q) - q|`, the trace and determinant of
# the 2x2 Jacobian of `P^k` on the shell, its class and (elliptic orbits) rotation number.

# %%
orbits = periodic_orbits.periodic_orbits(RBAR, PROTOCOL, MAX_PERIOD)
for o in orbits:
    print(f"period {o.period}: {o.kind:22s} trace {o.trace:9.4f}  det-1 {o.det - 1:8.1e}  "
          f"residual {o.residual:.1e}  rotation {o.rotation_number:.4f}  "
          f"points in the layer cap: {int(o.in_layer.sum())}")
assert all(o.residual <= 1e-12 for o in orbits)

# %% [markdown]
# ## Following the elliptic period-2 orbit in `Rbar`

# %%
p2 = [o for o in orbits if o.period == 2 and o.kind == "elliptic"][0]
down = continuation.continue_orbit(p2.points[0], RBAR, PROTOCOL, 2, "rbar", stop=0.5,
                                   step=0.04 if QUICK else 0.01)
up = continuation.continue_orbit(p2.points[0], RBAR, PROTOCOL, 2, "rbar", stop=0.95,
                                 step=0.04 if QUICK else 0.01)
values = np.concatenate([down.values[::-1], up.values])
trace = np.concatenate([down.trace[::-1], up.trace])
pts = np.concatenate([down.points[::-1], up.points])
print(f"trace from {trace.min():.3f} to {trace.max():.3f}: "
      f"{sorted(set(down.kind) | set(up.kind))}; events: "
      f"{[e.kind for e in down.events + up.events] or 'none'}")

# %% [markdown]
# ## Bias and island area against `Rbar`
# Bias from the tau-bias fit of the intensity of segregation (the paper's bins, `M` tracers
# per bin and direction); the island is the regular region (FTLE below `2 ln n / n`) that
# holds the period-2 orbit's points.

# %%
M = 5 if QUICK else 10
pf = jax.tree_util.tree_map(jnp.float64, PROTOCOL)


@jax.jit
def curve(x, gray, rbar):
    def step(c, _):
        c = exact.period_map_unchecked(c, pf, 1)
        return c, mixing.intensity(c, gray, rbar, EPS, 14)

    _, I = jax.lax.scan(step, x, None, length=200)
    return jnp.concatenate([mixing.intensity(x, gray, rbar, EPS, 14)[None], I])


bias, island = [], []
for rb in RBARS:
    x, gray = shells.seed_tracers(float(rb), EPS, 14, M)
    bias.append(float(mixing.fit_tau_bias(np.asarray(curve(x, gray, rb))).bias))
    q, _ = periodic_orbits.shell_newton(pts[np.argmin(np.abs(values - rb))], float(rb),
                                        PROTOCOL, 2)
    orb = periodic_orbits.orbit_report(q, float(rb), PROTOCOL, 2)
    field = ftle.ftle_field(float(rb), PROTOCOL, 40, 32, 32)
    island.append(islands.orbit_island(field, orb, PROTOCOL)[0])

fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
ax.plot(values, trace, "-", color="tab:blue", lw=2, label="trace of the period-2 orbit")
for y in (2, -2):
    ax.axhline(y, color="k", lw=0.8)
ax.set_xlabel("shell radius Rbar")
ax.set_ylabel("trace")
ax.set_ylim(-2.5, 2.5)
ax2 = ax.twinx()
ax2.plot(RBARS, bias, "o-", color="tab:red", label="bias")
ax2.plot(RBARS, island, "s-", color="tab:green", label="island fraction")
ax2.set_ylim(0, 1)
ax2.set_ylabel("bias, island area / bulk area")
h1, l1 = ax.get_legend_handles_labels()
h2, l2 = ax2.get_legend_handles_labels()
ax.legend(h1 + h2, l1 + l2, loc="lower left")
ax.set_title(f"θz = θx = 90°, ε = {EPS}")
plt.show()
print("bias peak at Rbar", RBARS[int(np.argmax(bias))], "| island peak at Rbar",
      RBARS[int(np.argmax(island))])

# %% [markdown]
# The trace stays inside (-2, 2): the period-2 orbit keeps its stability on the whole
# range, so a stability change does not explain the bias peak; the island around the orbit
# is what grows and shrinks with it (`validation/val_dynamics_orbits.py` shows it at full
# resolution for eps 0.15 and 0.05).
#
# ## Manifolds of the hyperbolic fixed point and a homoclinic point

# %%
fixed = [o for o in orbits if o.period == 1 and not o.in_layer[0]][0]
U = manifolds.manifold(fixed.points[0], RBAR, PROTOCOL, 1, "unstable", 1, ARCLENGTH)
S = manifolds.manifold(fixed.points[0], RBAR, PROTOCOL, 1, "stable", 1, ARCLENGTH)
homs = manifolds.homoclinic_points(U, S, max_points=1)
yc = float(shells.y_c(RBAR, EPS))
fig, ax = plt.subplots(figsize=(5.5, 5.5), constrained_layout=True)
for m, c in ((U, "tab:red"), (S, "tab:blue")):
    d = np.array(manifolds.lambert(m.points, RBAR))
    d[m.points[:, 1] > yc] = np.nan  # the layer cap is not on the disk
    ax.plot(d[:, 0], d[:, 1], "-", color=c, lw=1, label=f"{m.kind} manifold")
f = np.asarray(manifolds.lambert(fixed.points[0], RBAR))
ax.plot(*f, "kX", ms=10, label="fixed point")
if homs:
    ax.plot(*np.asarray(manifolds.lambert(homs[0].point, RBAR)), "m*", ms=16,
            label="homoclinic point")
    print(f"homoclinic point: gap {homs[0].gap:.1e}, angle {homs[0].angle:.2f} rad")
rim = np.sqrt(2 * RBAR * (RBAR + yc))
ax.add_patch(plt.Circle((0, 0), rim, fill=False))
ax.set_aspect("equal")
ax.set_xlabel("Lambert X")
ax.set_ylabel("Lambert Z")
ax.legend(loc="upper left", fontsize=8)
ax.set_title(f"θz = θx = 90°, Rbar = {RBAR}, ε = {EPS}")
plt.show()
