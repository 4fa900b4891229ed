"""Mixing of diffusing tracers measured on a band of shells around the shell they start on.

Diffusion moves tracers across the invariant shells of the symmetric tumbler, so the shell
measure of `tumbler_ode.analysis.mixing` (bins of one sphere) no longer applies as it
stands. The band measure keeps the paper's tracers and bins and counts each tracer on the
shell it is on now (MODEL.md, "Mixing on a band of shells"):

- **tracers**: the paper's `N^2 M^2` tracers on the bulk zone of shell `Rbar`
  (`shells.seed_tracers`), gray where `x >= 0`;
- **label**: a tracer's shell label `L = shells.shell_label(p, eps)` (`|p|` in the bulk;
  the cap formula in the flowing layer), a constant of the deterministic flow;
- **band**: the labels `|L - Rbar| <= w` (`0 < w < 1`; labels outside `(eps, 1)` do not
  occur, so the band is cut there by itself);
- **bins**: a tracer of the band in the bulk zone of its own shell `L` goes to the
  equal-area bin of that shell (`shells.bin_index_below(x, y, z, L, y_c(L), N)`: `N`
  longitude bins of `phi = atan2(x, z)` times `N` height bins of `(y + L)/(y_c(L) + L)`).
  On every shell these cells have equal area, so the `N^2` cells of the band have equal
  volume (the bulk volume of a cell is `int A(L)/N^2 dL` over the band, the same for
  all);
- **left out**, per period: tracers in the flowing layer (in no bin, as on a shell) and
  tracers outside the band (`outside_band`, a part of `left_out`);
- `I(n)` from the gray fraction of every non-empty bin with the one formula of
  `mixing.intensity_from_counts`, and the tau-bias fit of `mixing.fit_tau_bias`.

Without diffusion every label stays `Rbar` (up to rounding), no tracer leaves the band and
the band measure is the shell measure: the same bins, the same `I(n)` (tested).

`band_curve` measures point clouds given per period (any trajectory, any method);
`band_intensity_curve` seeds the tracers, advances them with a `Method` (the diffusion
method is a parameter: any method of `tumbler_ode.methods`) one period at a
time and measures them, keeping no trajectory; `peclet_sweep` runs it for several Peclet
numbers `Pe = 1/D` with one seed, and the exact map (`Pe = inf`) on the same tracers.
Every entry point (API, CLI `peclet`, a scene's `[outputs.intensity]` and
`[outputs.peclet]` with shell tracers) goes through `band_intensity_curve`, so the same
run gives bitwise the same numbers everywhere (tested).
"""

from __future__ import annotations

import functools
import inspect
import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from tumbler_ode import progress as progress_lines
from tumbler_ode.analysis import mixing
from tumbler_ode.core import model, shells
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.methods import Exact, Method, as_method

__all__ = [
    "WIDTH",
    "check_width",
    "band_bin_index",
    "band_counts",
    "band_intensity",
    "band_curve",
    "band_intensity_curve",
    "PecletSweep",
    "peclet_sweep",
    "write_sweep",
]

#: Default half-width `w` of the band of labels `Rbar +- w` (scenes, CLI, API).
WIDTH = 0.05


def check_width(width, name: str = "width") -> float:
    """Validate a band half-width: a finite number in the open interval `(0, 1)`."""
    if isinstance(width, bool) or not isinstance(width, int | float | np.floating | np.integer):
        raise ValueError(f"{name} (band half-width in tumbler radii) must be a number in "
                         f"(0, 1), got {width!r}")
    w = float(width)
    if not (math.isfinite(w) and 0.0 < w < 1.0):
        raise ValueError(f"{name} (band half-width in tumbler radii) must lie in (0, 1), "
                         f"got {w!r}")
    return w


# --------------------------------------------------------------------------------------
# The measure of one configuration (JAX, traceable in rbar, width, eps)
# --------------------------------------------------------------------------------------


def _band_index_xyz(x, y, z, rbar, width, eps, N):
    p = jnp.stack((x, y, z), axis=-1)
    lab = shells.shell_label(p, eps)
    inside = jnp.abs(lab - rbar) <= width
    b = shells.bin_index_below(x, y, z, lab, shells.y_c(lab, eps), N)
    # bins 0..N^2-1; N^2: in the flowing layer; N^2 + 1: outside the band
    return jnp.where(inside, jnp.where(b < 0, N * N, b), N * N + 1)


def band_bin_index(points, rbar, width, eps, N: int = 14):
    """Band bin of each point: `k*N + j` (height bin `k`, longitude bin `j` on the point's
    own shell), `N^2` for a point of the band in the flowing layer, `N^2 + 1` for a point
    outside the band `|label - rbar| <= width`.

    **Arguments:** `points` `(..., 3)`; `rbar` the seeding shell; `width` the band
    half-width; `eps` the layer depth (symmetric); `N` bins per direction (Python int).

    **Returns:** int array of shape `(...)`.
    """
    p = jnp.asarray(points, jnp.float64)
    return _index_jit(p, jnp.float64(rbar), jnp.float64(width), jnp.float64(eps), N=int(N))


@functools.partial(jax.jit, static_argnames=("N",))
def _index_jit(p, rbar, width, eps, N):
    return _band_index_xyz(p[..., 0], p[..., 1], p[..., 2], rbar, width, eps, N)


def _counts_xyz(x, y, z, gray, rbar, width, eps, N):
    seg = _band_index_xyz(x, y, z, rbar, width, eps, N) * 2 + jnp.asarray(gray, jnp.int32)
    c = jax.ops.segment_sum(jnp.ones(seg.shape, jnp.float64), seg,
                            num_segments=2 * (N * N + 2)).reshape(N * N + 2, 2)
    n = c[:, 0] + c[:, 1]
    return n[: N * N], c[: N * N, 1], n[N * N], n[N * N + 1]


def band_counts(points, gray, rbar, width, eps, N: int = 14):
    """Tracer counts of the band measure.

    **Returns:** `(n, g, in_layer, outside_band)`: the number of tracers and of gray
    tracers per bin (float arrays `(N^2,)`), the tracers of the band in the flowing layer
    and the tracers outside the band (float scalars; counts are exact in float64).
    """
    p = jnp.asarray(points, jnp.float64)
    return _counts_jit(p, jnp.asarray(gray, bool), jnp.float64(rbar), jnp.float64(width),
                       jnp.float64(eps), N=int(N))


@functools.partial(jax.jit, static_argnames=("N",))
def _counts_jit(p, gray, rbar, width, eps, N):
    return _counts_xyz(p[..., 0], p[..., 1], p[..., 2], gray, rbar, width, eps, N)


def _stats_xyz(x, y, z, gray, rbar, width, eps, N):
    n, g, lay, out = _counts_xyz(x, y, z, gray, rbar, width, eps, N)
    occ = n > 0
    # I of a random arrangement of these counts: E (c_i - c)^2 = c (1 - c) / n_i per bin
    floor = jnp.sum(jnp.where(occ, 1.0 / jnp.where(occ, n, 1.0), 0.0)) / jnp.sum(occ)
    return mixing.intensity_from_counts(n, g), lay + out, out, floor


@functools.partial(jax.jit, static_argnames=("N",))
def _stats_jit(pts, gray, rbar, width, eps, N):
    return _stats_xyz(pts[:, 0], pts[:, 1], pts[:, 2], gray, rbar, width, eps, N)


def band_intensity(points, gray, rbar, width, eps, N: int = 14):
    """Intensity of segregation of tracers in the band `rbar +- width` (module docstring).

    **Returns:** `(I, left_out, outside_band)` as Python numbers: `I` is NaN when no tracer
    is in a bin or all counted tracers have one colour; `left_out` counts the tracers in no
    bin (in the flowing layer, or outside the band), `outside_band` those outside the band.
    """
    p = jnp.asarray(points, jnp.float64).reshape(-1, 3)
    i, lo, out, _ = _stats_jit(p, jnp.asarray(gray, bool).reshape(-1), jnp.float64(rbar),
                               jnp.float64(width), jnp.float64(eps), N=int(N))
    return float(i), int(lo), int(out)


def band_curve(clouds: Iterable, gray, rbar, width, eps, N: int = 14):
    """The band measure of point clouds, one per period.

    **Arguments:** `clouds`: an array `(P, T, 3)` or an iterable of `(T, 3)` arrays (the
    tracers after periods `0, 1, ...`, in the same order as `gray`); `gray` boolean
    `(T,)`; `rbar`, `width`, `eps`, `N` as in `band_intensity`.

    **Returns:** `(I, left_out, outside_band)`: NumPy arrays of length `P` (float64, int64,
    int64).
    """
    model.check_scalar(rbar, "rbar")
    width = check_width(width)
    g = jnp.asarray(np.asarray(gray, bool))
    rows = []
    for c in clouds:
        c = np.asarray(c, np.float64)
        if c.ndim != 2 or c.shape != (g.shape[0], 3):
            raise ValueError(f"each point cloud must have shape (n_tracers, 3) = "
                             f"({g.shape[0]}, 3) like gray, got {c.shape}")
        rows.append(_stats_jit(jnp.asarray(c), g, jnp.float64(rbar), jnp.float64(width),
                               jnp.float64(eps), N=int(N)))
    if not rows:
        raise ValueError("clouds is empty: give the tracers after at least one period")
    I = np.array([float(r[0]) for r in rows])
    left = np.array([int(r[1]) for r in rows], np.int64)
    out = np.array([int(r[2]) for r in rows], np.int64)
    return I, left, out


# --------------------------------------------------------------------------------------
# A run: seed on the shell, advance with a method, measure in the band
# --------------------------------------------------------------------------------------


@functools.cache
def _takes_first_period(cls: type[Method]) -> bool:
    return "first_period" in inspect.signature(cls.period_map).parameters


def _one_period(method: Method, pts: np.ndarray, protocol: Protocol, n: int) -> np.ndarray:
    """The points after period `n + 1` from those after period `n`; a stochastic method
    (one whose `period_map` takes `first_period`) draws the paths of period `n`, so the run
    is that of one call over all periods."""
    kw = {"first_period": n} if _takes_first_period(type(method)) else {}
    r = method.period_map(pts, protocol, 1, **kw)
    if not np.all(r.success):
        raise RuntimeError(f"{method.describe()}: period {n + 1} failed for {r.failures} "
                           "tracers: " + "; ".join(r.messages()[:2]))
    return np.asarray(r.points, np.float64)


def band_intensity_curve(rbar, protocol: Protocol, periods: int = 200, *,
                         width: float = WIDTH, N: int = 14, M: int = 10,
                         method: Method | str | None = None, progress: bool = False,
                         on_period: Callable[[int], Any] | None = None) -> mixing.IntensityCurve:
    """`I(0..periods)` of the paper's tracers seeded on shell `rbar`, advanced by `method`
    and measured in the band of labels `rbar +- width` (module docstring).

    **Arguments:**

    - `rbar`: the seeding shell, in `(eps, 1)`; `protocol`: a symmetric `Protocol`.
    - `periods`: number of periods `p`.
    - `width`: band half-width `w`, in `(0, 1)` (tumbler radii; default `WIDTH`).
    - `N`, `M`: bins per direction and tracers per bin and direction.
    - `method`: a `Method` or a registry name (default: the exact map); the diffusion
      method with its `D`, step and seed (e.g. `Split(D=1e-3, seed=0)`, the Fickian
      split-step scheme, or the diffrax `SDE`). The tracers are
      advanced one period at a time (`period_map(points, protocol, 1)`, with
      `first_period=n` for a method that takes it), only the current period is kept.
    - `progress`: a bar on a terminal, lines with rate and time left in a log
      (`tumbler_ode.progress`); `on_period(n)`: called after each period (both leave the
      numbers unchanged).

    **Returns:** a `mixing.IntensityCurve` with the band fields (`width`,
    `outside_band`, `floor`) set. **Raises:** `ValueError` for bad input; `RuntimeError` if
    the method fails for a tracer.
    """
    eps = shells.check_shell_protocol(rbar, protocol, periods)
    periods = model.check_int(periods, "periods", 0)
    width = check_width(width)
    N = model.check_int(N, "N", 1)
    M = model.check_int(M, "M", 1)
    m = as_method(method)
    pts, gray = shells.seed_tracers(float(rbar), eps, N, M)
    pts = np.asarray(pts)
    g = jnp.asarray(gray)
    args = (jnp.float64(rbar), jnp.float64(width), jnp.float64(eps))
    rows = [_stats_jit(jnp.asarray(pts), g, *args, N=N)]
    # a bar on a terminal; lines with rate and time left in a log
    bar = progress_lines.bar(periods, desc=f"band I(n) [{m.name}]", unit="period",
                             enabled=progress)
    try:
        for n in range(periods):
            pts = _one_period(m, pts, protocol, n)
            rows.append(_stats_jit(jnp.asarray(pts), g, *args, N=N))
            if bar is not None:
                bar.update(1)
            if on_period is not None:
                on_period(n + 1)
    finally:
        if bar is not None:
            bar.close()
    I = np.array([float(r[0]) for r in rows])
    left = np.array([int(r[1]) for r in rows], np.int64)
    out = np.array([int(r[2]) for r in rows], np.int64)
    floor = np.array([float(r[3]) for r in rows])
    return mixing.IntensityCurve(I, left, N * N * M * M, float(rbar), protocol, N, M,
                                 m.describe(), width=width, outside_band=out, floor=floor)


# --------------------------------------------------------------------------------------
# The Peclet sweep
# --------------------------------------------------------------------------------------


class PecletSweep(NamedTuple):
    """Band curves for several Peclet numbers (`peclet_sweep`).

    - `pe`: `(K,)` the Peclet numbers (`inf`: the exact map on the same tracers, last when
      asked for); `D`: `(K,)` the diffusion coefficients `1/Pe`;
    - `curves`: the band measure's `mixing.IntensityCurve`s in the same order;
      `I`: `(K, periods + 1)`;
    - `fit`: `mixing.fit_tau_bias` of the rows of `I` (arrays of shape `(K,)`);
    - `method`: the diffusing method's description at the first Pe.
    """

    pe: np.ndarray
    D: np.ndarray
    curves: list
    I: np.ndarray
    fit: mixing.TauBiasFit
    method: str

    def rows(self) -> list[dict]:
        """One dict per Pe: `Pe, D, tau, bias, r2, rmse, status, I_last, left_out_max,
        outside_last, floor_last` (what `peclet.csv` holds)."""
        out = []
        f = [np.asarray(a) for a in (self.fit.tau, self.fit.bias, self.fit.r2, self.fit.rmse,
                                     self.fit.status)]
        for k, c in enumerate(self.curves):
            out.append({"Pe": float(self.pe[k]), "D": float(self.D[k]),
                        "tau": float(f[0][k]), "bias": float(f[1][k]),
                        "r2": float(f[2][k]), "rmse": float(f[3][k]),
                        "status": str(f[4][k]), "I_last": float(c.I[-1]),
                        "left_out_max": int(c.left_out.max()),
                        "outside_last": int(c.outside_band[-1]),
                        "floor_last": float(c.floor[-1])})
        return out


def _with_diffusion(method: Method, D: float) -> Method:
    f = getattr(method, "with_diffusion", None)
    if f is None:
        raise ValueError(f"method {method.describe()!r} has no diffusion coefficient (it "
                         "needs a with_diffusion(D) method, like Split or SDE)")
    return f(D)


def peclet_sweep(rbar, protocol: Protocol, periods: int, pe: Sequence[float], *,
                 method: Method | str = "split", width: float = WIDTH, N: int = 14,
                 M: int = 10, deterministic: bool = True, progress: bool = False,
                 on_run: Callable[[int, float], Any] | None = None) -> PecletSweep:
    """The band measure for each Peclet number `Pe = 1/D` (`band_intensity_curve` with
    `method.with_diffusion(1/Pe)`: the same options and seed, so the same Brownian paths
    scaled by `sqrt(2 D)`), and with `deterministic` the exact map on the same tracers
    (`Pe = inf`, last).

    **Arguments:** `rbar`, `protocol`, `periods`, `width`, `N`, `M`, `progress` as in
    `band_intensity_curve`; `pe`: positive Peclet numbers; `method`: the diffusion method
    (default `"split"`, the Fickian split-step scheme `methods.Split`; its `D` is
    replaced); `on_run(k, Pe)`: called before run `k`.

    **Returns:** a `PecletSweep`.
    """
    # lazy: only the SDE needs it (deterministic runs never import the SDE machinery)
    from tumbler_ode.effects import diffusion

    shells.check_shell_protocol(rbar, protocol, periods)
    check_width(width)
    pes = [float(model.check_positive(v, "Pe")) for v in pe]
    if not pes:
        raise ValueError("pe is empty: give at least one Peclet number")
    base = as_method(method)
    runs = [(v, _with_diffusion(base, diffusion.diffusivity(v))) for v in pes]
    if deterministic:
        runs.append((math.inf, Exact()))
    curves = []
    for k, (v, m) in enumerate(runs):
        if on_run is not None:
            on_run(k, v)
        curves.append(band_intensity_curve(rbar, protocol, periods, width=width, N=N, M=M,
                                           method=m, progress=progress))
    I = np.stack([c.I for c in curves])
    D = np.array([0.0 if math.isinf(v) else diffusion.diffusivity(v) for v, _ in runs])
    return PecletSweep(np.array([v for v, _ in runs]), D, curves, I,
                       mixing.fit_tau_bias(I), runs[0][1].describe())


def write_sweep(rows: list[dict], curves, csv_path, curves_path) -> None:
    """Write a Peclet sweep: `csv_path` with one row per Pe (the keys of `rows`, floats to
    10 significant digits) and `curves_path` with `n` and one `I(n)` column per Pe at full
    precision (`I_Pe<Pe>`; the column `I_Peinf` is the exact map). The files of the scene
    output `[outputs.peclet]` and of the CLI's `peclet`."""
    keys = list(rows[0])
    with open(csv_path, "w") as fh:
        fh.write(",".join(keys) + "\n")
        for r in rows:
            fh.write(",".join(f"{r[k]:.10g}" if isinstance(r[k], float) else str(r[k])
                              for k in keys) + "\n")
    curves = [np.asarray(c) for c in curves]
    p = len(curves[0]) - 1
    np.savetxt(curves_path, np.column_stack([np.arange(p + 1)] + curves), delimiter=",",
               comments="", fmt="%.17g", header="n," + ",".join(f"I_Pe{r['Pe']:g}"
                                                                 for r in rows))
