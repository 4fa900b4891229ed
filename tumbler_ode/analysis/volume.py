"""Mixing in the volume: the non-symmetric tumbler (`eps_z != eps_x`).

With different layer depths there are no invariant shells, so material moves across radii
and mixing is three-dimensional. This module measures it in the half ball, with the
conventions of MODEL.md carried over from a shell to the volume:

- **Sampling region** (the volume's "bulk zone"): `y <= -eps_s * sqrt(1 - x^2 - z^2)` with
  `eps_s = max(eps_z, eps_x)`: tracers in the flowing layer of *either* rotation at sampling
  time are left out (counted in no bin; reported). For `eps_z == eps_x` this is the bulk of
  both rotations, and at radius `r = |p|` it is exactly the bulk zone `y <= y_c(r, eps_s)` of
  the sphere of radius `r` (`shells.y_c`), non-empty for `r > eps_s`.
- **Equal-volume bins**: `K` radial bins `[r_k, r_{k+1}]` of equal bulk volume (the bulk zone
  of the sphere of radius `r` has area `A(r) = 2 pi r (r + y_c(r))`, so the bulk volume inside
  radius `r` is `V(r) = int_{eps_s}^r A`), times `N` longitude bins of `phi = atan2(x, z)` in
  `[-pi, pi)`, times `N` bins of the normalised height `t = (y + r)/(y_c(r) + r)` in `[0, 1]`.
  On every sphere the `(phi, t)` cells have equal area, so all `K N^2` bins have equal volume.
- **Tracers**: `Mr x M x M` per bin at the cell centres of an even grid in
  `(V(r), phi, t)`, i.e. uniform in volume (a regular grid in volume); gray where `x >= 0`.
  For even `N` every bin is all gray or all black, so `I(0) = 1` exactly. Tracers are
  seeded in the sampling region only, like the paper's tracers on the bulk zone of a shell.
- `I(n)` from the gray fraction of every non-empty bin, exactly as on a shell
  (`I = mean((c_i - <c>)^2) / (<c>(1 - <c>))`), and the tau-bias fit of
  `tumbler_ode.analysis.mixing`.

In the symmetric limit a tracer stays on its shell, so with `Mr = 1` each radial bin holds
the tracers of one shell, seeded and binned exactly as `shells.seed_tracers` does;
`symmetric_limit_check` compares the volume `I(n)` with the shell results averaged by
volume (equal-volume radial bins: the plain mean).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from tumbler_ode.analysis import mixing
from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol

if TYPE_CHECKING:
    from tumbler_ode.effects.diffusion import DiffusionResult

__all__ = [
    "sampling_eps",
    "radial_edges",
    "seed_volume_tracers",
    "volume_bin_index",
    "volume_intensity",
    "VolumeCurve",
    "intensity_curve_volume",
    "intensity_curve_volume_batch",
    "SymmetricLimit",
    "symmetric_limit_check",
    "SHARE_BANDS",
    "region_fractions",
    "DiffusionCurve",
    "intensity_from_trajectory",
    "intensity_curve_diffusion",
]


def _layer_depths(protocol) -> tuple[float, float]:
    """`(eps_z, eps_x)` of a `Protocol` as floats (its angles may be arrays: a batch)."""
    if not isinstance(protocol, Protocol):
        raise ValueError(f"protocol must be a tumbler_ode.Protocol (its layer depths define "
                         f"the sampling region), got {type(protocol).__name__}")
    ez = model.check_scalar(protocol.eps_z, "eps_z")
    ex = model.check_scalar(protocol.eps_x, "eps_x")
    return float(ez), float(ex)


def sampling_eps(protocol: Protocol) -> float:
    """Depth parameter of the sampling region of a protocol: `max(eps_z, eps_x)`."""
    return max(_layer_depths(protocol))


def _bulk_area(r, eps_s):
    """Area of the bulk zone of the sphere of radius `r` (0 for `r <= eps_s`), NumPy."""
    r = np.asarray(r, dtype=np.float64)
    yc = np.asarray(shells.y_c(np.maximum(r, eps_s), eps_s))
    return np.where(r > eps_s, 2 * np.pi * r * np.maximum(r + yc, 0.0), 0.0)


def _volume_table(eps_s, n=20001):
    """`(r, V(r))` on a fine grid of `[eps_s, 1]` (trapezoidal rule of `A(r)`)."""
    r = np.linspace(eps_s, 1.0, n)
    a = _bulk_area(r, eps_s)
    v = np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * np.diff(r))])
    return r, v


def radial_edges(eps_s, K: int):
    """`K + 1` radii `eps_s = r_0 < ... < r_K = 1` bounding `K` radial bins of equal bulk
    volume (see the module docstring)."""
    r, v = _volume_table(eps_s)
    return np.interp(np.linspace(0.0, v[-1], K + 1), v, r)


def _check_counts(**kw):
    for name, v in kw.items():
        model.check_int(v, name, 1)


def seed_volume_tracers(protocol: Protocol, K: int = 6, N: int = 14, M: int = 3,
                        Mr: int = 3):
    """Tracers uniform in volume in the sampling region of `protocol` (its layer depths)
    and their colour.

    `Mr x M x M` tracers per bin (`K` radial x `N` longitude x `N` height bins) at cell centres
    of an even grid in `(V(r), phi, t)` (module docstring); gray where `x >= 0`.

    **Returns:** `(points, gray, edges)`: array `(K N^2 Mr M^2, 3)`, boolean array, and the
    radial bin edges `(K + 1,)` (NumPy).
    """
    eps_s = sampling_eps(protocol)
    _check_counts(K=K, N=N, M=M, Mr=Mr)
    r_tab, v_tab = _volume_table(eps_s)
    nr = K * Mr
    r = np.interp((np.arange(nr) + 0.5) / nr * v_tab[-1], v_tab, r_tab)
    na = N * M
    c = (np.arange(na) + 0.5) / na
    phi = -np.pi + 2 * np.pi * c
    rr, tt, pp = np.meshgrid(r, c, phi, indexing="ij")
    yc = np.asarray(shells.y_c(rr, eps_s))
    y = -rr + tt * (yc + rr)
    s = np.sqrt(np.maximum(rr * rr - y * y, 0.0))
    pts = np.stack((s * np.sin(pp), y, s * np.cos(pp)), axis=-1).reshape(-1, 3)
    return pts, pts[:, 0] >= 0.0, radial_edges(eps_s, K)


def _bin_index_xyz(x, y, z, edges, eps_s, N):
    r = jnp.sqrt(x * x + y * y + z * z)
    yc = shells.y_c(jnp.minimum(r, 1.0), eps_s)
    inside = (y <= -model.delta_plane(x, z, eps_s)) & (r > edges[0])
    k = jnp.clip(jnp.searchsorted(edges, r, side="right") - 1, 0, edges.shape[0] - 2)
    phi = jnp.arctan2(x, z)
    j = jnp.floor((phi + jnp.pi) * (N / (2.0 * jnp.pi))).astype(jnp.int32)
    j = jnp.where(j >= N, j - N, jnp.maximum(j, 0))
    den = jnp.where(inside, yc + r, 1.0)
    i = jnp.clip(jnp.floor((y + r) / den * N).astype(jnp.int32), 0, N - 1)
    return jnp.where(inside, (k * N + i) * N + j, -1)


def volume_bin_index(points, protocol: Protocol, K: int = 6, N: int = 14):
    """Bin of each point: `(k*N + i)*N + j` (radial bin `k`, height bin `i`, longitude bin
    `j`), or `-1` outside the sampling region of `protocol` (in the flowing layer of either
    rotation)."""
    eps_s = sampling_eps(protocol)
    p = jnp.asarray(points, jnp.float64)
    edges = jnp.asarray(radial_edges(eps_s, K))
    return _bin_index_xyz(p[..., 0], p[..., 1], p[..., 2], edges, eps_s, N)


def _counts(x, y, z, gray, edges, eps_s, N, nb):
    b = _bin_index_xyz(x, y, z, edges, eps_s, N)
    seg = jnp.where(b < 0, nb, b)
    g = jnp.asarray(gray, jnp.float64)
    n = jax.ops.segment_sum(jnp.ones_like(g), seg, num_segments=nb + 1)
    ng = jax.ops.segment_sum(g, seg, num_segments=nb + 1)
    return n, ng


#: The intensity of segregation from bin counts: the one formula (`mixing`), on volume bins.
_intensity = mixing.intensity_from_counts


def _stats(x, y, z, gray, edges, eps_s, N, nb):
    n, g = _counts(x, y, z, gray, edges, eps_s, N, nb)
    return _intensity(n[:-1], g[:-1]), n[-1], g[-1], jnp.sum(g[:-1])


def volume_intensity(points, gray, protocol: Protocol, K: int = 6, N: int = 14):
    """Intensity of segregation of tracers in the volume (equal-volume bins; tracers outside
    the sampling region of `protocol` left out). **Returns:** `(I, left_out,
    gray_left_out)`."""
    eps_s = sampling_eps(protocol)
    p = jnp.asarray(points, jnp.float64)
    edges = jnp.asarray(radial_edges(eps_s, K))
    i, l, gl, _ = _stats(p[:, 0], p[:, 1], p[:, 2], jnp.asarray(gray), edges, eps_s, N,
                         K * N * N)
    return float(i), int(l), int(gl)


@functools.partial(jax.jit, static_argnames=("periods", "N", "nb", "order"))
def _curves_jit(pts, gray, edges, eps_s, eps_z, eps_x, tz, tx, periods, N, nb, order):
    def run(tz1, tx1):
        pr = Protocol(eps_z, eps_x, tz1, tx1, order)

        def step(c, _):
            c = exact.period_map_components(*c, pr, 1)
            return c, _stats(*c, gray, edges, eps_s, N, nb)

        c0 = (pts[:, 0], pts[:, 1], pts[:, 2])
        s0 = _stats(*c0, gray, edges, eps_s, N, nb)
        _, s = lax.scan(step, c0, None, length=periods)
        return tuple(jnp.concatenate([a[None], b]) for a, b in zip(s0, s, strict=True))

    return jax.vmap(run)(tz, tx)


class VolumeCurve(NamedTuple):
    """Intensity curves in the volume (NumPy arrays, one row per run).

    - `I`: `(B, periods + 1)`; `left_out`, `gray_left_out`: tracers (and gray tracers) outside
      the sampling region at each sample; `gray_in_bins`: gray tracers counted in bins;
      `n_tracers`, `n_gray`: totals (`gray_in_bins + gray_left_out == n_gray`);
    - `theta_z`, `theta_x`: `(B,)` radians; `eps_z`, `eps_x`, `K`, `N`, `M`, `Mr`, `edges`;
      `order` of the rotations.
    """

    I: np.ndarray
    left_out: np.ndarray
    gray_left_out: np.ndarray
    gray_in_bins: np.ndarray
    n_tracers: int
    n_gray: int
    theta_z: np.ndarray
    theta_x: np.ndarray
    eps_z: float
    eps_x: float
    K: int
    N: int
    M: int
    Mr: int
    edges: np.ndarray
    order: str = "zx"

    def curve(self, b: int = 0) -> mixing.IntensityCurve:
        """Row `b` as the one curve type of every measure, `mixing.IntensityCurve` (`rbar`
        `None`: the volume has no seeding shell; `N`, `M` the per-direction counts)."""
        b = model.check_int(b, "b", 0)
        if b >= len(self.I):
            raise ValueError(f"b = {b} is out of range: this batch has {len(self.I)} runs")
        p = Protocol(self.eps_z, self.eps_x, float(self.theta_z[b]), float(self.theta_x[b]),
                     order=self.order)
        return mixing.IntensityCurve(
            np.asarray(self.I[b]), np.asarray(self.left_out[b]), self.n_tracers, None, p,
            self.N, self.M, f"exact (volume measure: K={self.K} radial bands, Mr={self.Mr})")


def intensity_curve_volume_batch(protocol: Protocol, periods: int = 200,
                                 K: int = 6, N: int = 14, M: int = 3,
                                 Mr: int = 3) -> VolumeCurve:
    """Intensity curves `I(0..periods)` in the volume for several angle pairs.

    **Arguments:** `protocol`: a `Protocol` with scalar layer depths and angle arrays
    `theta_z`, `theta_x` of length `B` (radians; or scalars); `periods`; the tracer counts.
    One tracer set (`seed_volume_tracers`) for the layer depths `eps_z`, `eps_x`; the runs
    are vmapped, periods streamed with `lax.scan`. Compiled once per
    `(periods, N, K, number of tracers, batch size)`.

    **Returns:** a `VolumeCurve`.
    """
    eps_z, eps_x = _layer_depths(protocol)
    tz = np.atleast_1d(np.asarray(protocol.theta_z, dtype=np.float64))
    tx = np.atleast_1d(np.asarray(protocol.theta_x, dtype=np.float64))
    tz, tx = np.broadcast_arrays(tz, tx)
    model.check_int(periods, "periods", 0)
    _check_counts(periods=periods + 1)
    pts, gray, edges = seed_volume_tracers(protocol, K, N, M, Mr)
    eps_s = sampling_eps(protocol)
    i_c, l_c, gl_c, gb_c = _curves_jit(
        jnp.asarray(pts), jnp.asarray(gray), jnp.asarray(edges), jnp.float64(eps_s),
        jnp.float64(eps_z), jnp.float64(eps_x), jnp.asarray(tz), jnp.asarray(tx),
        periods=int(periods), N=int(N), nb=int(K * N * N), order=protocol.order)
    return VolumeCurve(np.asarray(i_c), np.asarray(l_c).astype(np.int64),
                       np.asarray(gl_c).astype(np.int64), np.asarray(gb_c).astype(np.int64),
                       len(pts), int(gray.sum()), tz, tx,
                       float(eps_z), float(eps_x), int(K), int(N), int(M), int(Mr),
                       np.asarray(edges), protocol.order)


def intensity_curve_volume(protocol: Protocol, periods: int = 200, K: int = 6,
                           N: int = 14, M: int = 3, Mr: int = 3) -> VolumeCurve:
    """`intensity_curve_volume_batch` for one protocol (scalars); rows of length 1."""
    exact.check_protocol(None, protocol, periods)
    return intensity_curve_volume_batch(protocol, periods, K, N, M, Mr)


class SymmetricLimit(NamedTuple):
    """Volume `I(n)` against shell results averaged by volume (symmetric case).

    - `I_volume`: `(periods + 1,)`; `I_shells`: `(K, periods + 1)`, one shell per radial bin
      (at the tracers' radius, `Mr = 1`); `I_shell_mean`: their mean (equal volumes);
    - `radii`: the shells' labels; `max_abs_diff`: `max_n |I_volume - I_shell_mean|`;
    - `fit_volume`, `fit_shell_mean`: `mixing.fit_tau_bias` of both curves.
    """

    I_volume: np.ndarray
    I_shells: np.ndarray
    I_shell_mean: np.ndarray
    radii: np.ndarray
    max_abs_diff: float
    fit_volume: mixing.TauBiasFit
    fit_shell_mean: mixing.TauBiasFit


def symmetric_limit_check(protocol: Protocol, periods: int = 50, K: int = 6, N: int = 14,
                          M: int = 3) -> SymmetricLimit:
    """Run the volume measure with `eps_z = eps_x = eps` and `Mr = 1`, and the shell measure
    (`mixing.intensity_curve_batch`, `N`, `M`) on the shell of each radial bin; the volume
    `I(n)` should match the shells' mean within noise (`~1/M^2` per shell)."""
    exact.check_protocol(None, protocol, periods)
    protocol.eps  # noqa: B018  (a one-line ValueError unless the layer depths are equal)
    vc = intensity_curve_volume(protocol, periods, K, N, M, 1)
    pts, _, _ = seed_volume_tracers(protocol, K, N, M, 1)
    radii = np.unique(np.round(np.linalg.norm(pts, axis=1), 12))
    i_s, _ = mixing.intensity_curve_batch(radii, protocol, periods, N=N, M=M)
    i_s = np.asarray(i_s)
    mean = i_s.mean(axis=0)
    iv = vc.I[0]
    return SymmetricLimit(iv, i_s, mean, radii, float(np.max(np.abs(iv - mean))),
                          mixing.fit_tau_bias(iv), mixing.fit_tau_bias(mean))


#: Radial band edges of `region_fractions` (shares `r^3` differences).
SHARE_BANDS = (0.0, 0.5, 0.8, 1.0)


def region_fractions(points, protocol: Protocol) -> dict:
    """Fractions of tracers in regions of known volume share of the half ball, for the
    check that a well-mixed (uniform) state stays uniform.

    Regions: the flowing layer of each rotation of `protocol` (share `eps` exactly: the
    layer's volume is `int delta dA = eps 2 pi / 3`), the radial bands `SHARE_BANDS` (shares
    `r_{k+1}^3 - r_k^3`), and the four quarters `sign(x), sign(z)` (the half ball's octants,
    share 1/4).

    **Returns:** `{name: (fraction, share, z)}` with `z = (fraction - share) / sd`, the
    binomial standard deviation `sd = sqrt(share (1 - share) / n)` of `n` independent
    uniform tracers.
    """
    eps_z, eps_x = _layer_depths(protocol)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = p.shape[0]
    r = np.linalg.norm(p, axis=1)
    masks = {
        "layer z": np.asarray(model.in_layer(p, "z", eps_z)),
        "layer x": np.asarray(model.in_layer(p, "x", eps_x)),
    }
    shares = {"layer z": float(eps_z), "layer x": float(eps_x)}
    for a, b in zip(SHARE_BANDS[:-1], SHARE_BANDS[1:], strict=True):
        k = f"{a:g} <= r < {b:g}"
        masks[k] = (r >= a) & (r < b) if b < 1.0 else (r >= a)
        shares[k] = b ** 3 - a ** 3
    for sx in (1, -1):
        for sz in (1, -1):
            k = f"x{'>' if sx > 0 else '<'}0 z{'>' if sz > 0 else '<'}0"
            masks[k] = (sx * p[:, 0] > 0) & (sz * p[:, 2] > 0)
            shares[k] = 0.25
    out = {}
    for k, m in masks.items():
        f, s = float(m.mean()), shares[k]
        out[k] = (f, s, (f - s) / np.sqrt(s * (1.0 - s) / n))
    return out


# --------------------------------------------------------------------------------------
# Diffusing tracers: the volume measure of a stored trajectory
# --------------------------------------------------------------------------------------


class DiffusionCurve(NamedTuple):
    """Result of `intensity_curve_diffusion`.

    - `I`: intensity of segregation in the volume, `I(0..periods)` (the equal-volume bins of
      this module);
    - `left_out`: tracers outside the sampling region (in a layer) at each `n`;
    - `I_se`: bootstrap standard error of `I(n)` from the tracer count (NaN without
      `bootstrap`);
    - `fit`: `mixing.fit_tau_bias` of `I`;
    - `result`: the `effects.diffusion.DiffusionResult` of the run (its per-tracer
      statistics).
    """

    I: np.ndarray
    left_out: np.ndarray
    I_se: np.ndarray
    fit: mixing.TauBiasFit
    result: DiffusionResult


def intensity_from_trajectory(traj, gray, protocol: Protocol, *, K: int = 6, N: int = 14,
                              bootstrap: int = 0, seed: int = 0):
    """`I(n)` in the volume (`volume_intensity`) of a stored trajectory (any method: the
    exact map, the SDE, the split scheme), with an optional bootstrap standard error from
    the tracer count.

    **Arguments:** `traj` of shape `(periods + 1, n_tracers, 3)`; `gray` boolean
    `(n_tracers,)`; `protocol` (its layer depths define the sampling region); `K`, `N` the
    volume bins; `bootstrap`: number of resamplings of the tracers with replacement (0: no
    error estimate); `seed` of the resampling.

    **Returns:** `(I, left_out, I_se)`, NumPy arrays of length `periods + 1` (`I_se` NaN
    without `bootstrap`).
    """
    traj = np.asarray(traj, dtype=np.float64)
    gray = np.asarray(gray, dtype=bool)
    if traj.ndim != 3 or traj.shape[-1] != 3 or traj.shape[1] != gray.shape[0]:
        raise ValueError(f"traj must have shape (periods + 1, n_tracers, 3) with n_tracers = "
                         f"len(gray) = {gray.shape[0]}, got {traj.shape}")
    bootstrap = model.check_int(bootstrap, "bootstrap", 0)
    _layer_depths(protocol)  # a one-line error before the loop for a bad protocol
    I = np.empty(traj.shape[0])
    left = np.empty(traj.shape[0], np.int64)
    se = np.full(traj.shape[0], np.nan)
    rng = np.random.default_rng(seed)
    idx = [rng.integers(0, gray.shape[0], gray.shape[0]) for _ in range(bootstrap)]
    for n, p in enumerate(traj):
        I[n], left[n], _ = volume_intensity(p, gray, protocol, K, N)
        if bootstrap:
            b = [volume_intensity(p[i], gray[i], protocol, K, N)[0] for i in idx]
            se[n] = np.std(b, ddof=1) if bootstrap > 1 else np.nan
    return I, left, se


def intensity_curve_diffusion(protocol: Protocol, periods: int, *, D, where: str = "layer",
                              key=0, solver: str = "heun", dt: float = 0.01, K: int = 6,
                              N: int = 14, M: int = 3, Mr: int = 3,
                              bootstrap: int = 0) -> DiffusionCurve:
    """`I(n)`, `n = 0..periods`, with diffusion (the diffrax SDE,
    `effects.diffusion.trajectory`), on the volume measure, and its tau-bias fit.

    Tracers leave their shells when they diffuse, so the measure is the volume one:
    `K` radial bins of equal bulk volume times `N x N` equal-area bins of each sphere,
    `Mr M^2` tracers per bin (`seed_volume_tracers`), gray where `x >= 0` (`I(0) = 1`),
    tracers in a layer at the sampling instant left out.

    **Arguments:** `protocol`, `periods`; `D`, `where`, `key`, `solver`, `dt` as in
    `effects.diffusion.period_map`; `K, N, M, Mr` the bins and tracers; `bootstrap` as in
    `intensity_from_trajectory`.

    **Returns:** a `DiffusionCurve`.
    """
    # lazy: only the SDE needs it (deterministic runs never import the SDE machinery)
    from tumbler_ode.effects import diffusion

    exact.check_protocol(None, protocol, periods, 1)
    pts, gray, _ = seed_volume_tracers(protocol, K, N, M, Mr)
    res = diffusion.trajectory(pts, protocol, periods, D=D, where=where, key=key,
                               solver=solver, dt=dt)
    I, left, se = intensity_from_trajectory(res.points, gray, protocol, K=K, N=N,
                                            bootstrap=bootstrap)
    return DiffusionCurve(I, left, se, mixing.fit_tau_bias(I), res)
