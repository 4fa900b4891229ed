"""Mixing on invariant shells: intensity of segregation and its tau-bias fit.

Conventions are those of `docs/MODEL.md` (bins, tracers, initial condition, layer tracers
at sampling time), implemented by `tumbler_ode.core.shells`:

- the bulk zone of shell `Rbar` is cut into `N x N` equal-area bins; `M x M` tracers per bin,
  gray where `x >= 0`;
- after each whole period the tracers in the flowing layer are left out (no bin), empty
  bins are skipped; `c_i` is the gray fraction of bin `i`, `<c>` the mean over non-empty
  bins and `I = mean((c_i - <c>)^2) / (<c>(1 - <c>))`;
- the fit `I(n) ~ (I(0) - bias) exp(-n/tau) + bias` over `n = 0..p` (least squares).

One compiled kernel (`intensity_curves_unchecked`: the tracers of a group of runs of one
protocol concatenated and advanced together in calls of `CHUNK` exact periods, keeping
only each run's `I(n)` and left-out count, never a trajectory) serves every entry point:
a single run is a group of one, a study task a group of all its shells, and a run's numbers
do not depend on the group it is in (tested), so the same run gives bitwise-identical
numbers through the API, the CLI, a scene and the study.
`intensity_curve` is the checked single-run entry point (subject `rbar` first, then the
`Protocol`, then `periods`); it can also stream through an integrator method period by
period. `intensity_curve_batch` loops the kernel over runs.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from tumbler_ode import guard, progress
from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.methods import Method, as_method

__all__ = [
    "FIT_STATUSES",
    "FIT_CONDITIONS",
    "FIT_SEVERITY",
    "bin_counts",
    "intensity",
    "intensity_from_counts",
    "intensity_left",
    "intensity_left_xyz",
    "CHUNK",
    "intensity_curve_batch",
    "intensity_curve_unchecked",
    "intensity_curves_unchecked",
    "seed_unchecked",
    "IntensityCurve",
    "intensity_curve",
    "TauBiasFit",
    "fit_statuses",
    "fit_tau_bias",
    "tau_bias_model",
]



# --------------------------------------------------------------------------------------
# Intensity of segregation of one configuration
# --------------------------------------------------------------------------------------


def bin_counts(points, gray, rbar, eps, N: int = 14):
    """Tracer counts per bin of shell `rbar`.

    **Arguments:**

    - `points`: tracer positions, shape `(T, 3)`, on shell `rbar`.
    - `gray`: boolean array of shape `(T,)`, the colour of each tracer.
    - `rbar`, `eps`: shell label and layer depth (may be traced).
    - `N`: bins per direction (Python int).

    **Returns:** `(n, g, left_out)`: float arrays of shape `(N^2,)` with the number of
    tracers and of gray tracers in each bin (`shells.bin_index` order), and the number of
    tracers in the flowing layer (in no bin).
    """
    p = jnp.asarray(points)
    return _bin_counts_xyz(p[..., 0], p[..., 1], p[..., 2], gray, rbar, eps, N)


def _bin_counts_xyz(x, y, z, gray, rbar, eps, N):
    # one scatter-add over (bin, colour) pairs instead of one per count: the layer is
    # segment N^2; counts are exact in float64
    b = shells.bin_index_components(x, y, z, rbar, eps, N)
    seg = jnp.where(b < 0, N * N, b) * 2 + jnp.asarray(gray, jnp.int32)
    c = jax.ops.segment_sum(jnp.ones(seg.shape, jnp.float64), seg,
                            num_segments=2 * N * N + 2).reshape(N * N + 1, 2)
    n = c[:, 0] + c[:, 1]
    return n[:-1], c[:-1, 1], n[-1]


def intensity_from_counts(n, g):
    """Intensity of segregation from bin counts: `n` tracers and `g` gray tracers per bin
    (arrays of one shape, last axis the bins); empty bins skipped, NaN when every counted
    tracer has one colour. The one formula of every measure (shell, volume, band)."""
    occ = n > 0
    c = jnp.where(occ, g / jnp.where(occ, n, 1.0), 0.0)
    nb = jnp.sum(occ)
    cm = jnp.sum(c) / nb
    var = jnp.sum(jnp.where(occ, (c - cm) ** 2, 0.0)) / nb
    return var / (cm * (1.0 - cm))


def intensity_left(points, gray, rbar, eps, N):
    """`(I, left)`: `intensity` of tracers on shell `rbar` and the number of tracers left
    out (in the flowing layer). Traceable; `N` static."""
    p = jnp.asarray(points)
    return intensity_left_xyz(p[..., 0], p[..., 1], p[..., 2], gray, rbar, eps, N)


def intensity_left_xyz(x, y, z, gray, rbar, eps, N):
    """`intensity_left` of tracers given by their coordinate arrays `x, y, z`."""
    n, g, left = _bin_counts_xyz(x, y, z, gray, rbar, eps, N)
    return intensity_from_counts(n, g), left


def intensity(points, gray, rbar, eps, N: int = 14):
    """Intensity of segregation `I` of tracers on shell `rbar` (MODEL.md conventions).

    Tracers in the flowing layer are left out, empty bins are skipped; `I` is `NaN` when
    every counted tracer has the same colour (`<c>` is 0 or 1). Traceable (jit/vmap) in
    `points`, `gray`, `rbar`, `eps`; `N` is static.

    **Returns:** a scalar array.
    """
    return intensity_left(points, gray, rbar, eps, N)[0]


# --------------------------------------------------------------------------------------
# Intensity curves: one compiled kernel for every entry point
# --------------------------------------------------------------------------------------

#: Periods per call of the compiled kernel. Every entry point (the API with or without a
#: progress bar, the CLI, scenes, the study, the validation scripts) advances a run through
#: the same compiled kernel in calls of at most `CHUNK` periods (a `fori_loop` with a
#: traced trip count: a shorter last chunk runs the same executable), so the same run gives
#: bitwise-identical `I(n)` everywhere; progress is reported between calls.
CHUNK = 25


def _chunk(blocks, protocol, k, N, R):
    """Advance the concatenated tracers of `R` runs by `k <= CHUNK` exact periods;
    `(xyz, I, left)`: the new positions and `(I, left)` of each run after each period in
    the first `k` rows of arrays of shape `(CHUNK, R)` (NaN / 0 after them).

    `blocks = (x, y, z, code, rbar_t, yc_t)`, each of shape `(G, B)`: the tracers cut into
    `G` blocks of `B` (`_blocks`), the last one padded with copies of a tracer whose
    `code` is the padding segment `2 S R` (counted nowhere). Each block is advanced through
    all `k` periods before the next one starts (a `scan` over blocks, a `fori_loop` over
    periods inside), adding its tracers' bins to integer counts of shape `(CHUNK, 2 S R + 1)`:
    the block's positions stay in the core's cache for the whole chunk instead of streaming
    all `G B` tracers through memory every period. Counts are integers, so their sum does not
    depend on the blocks; `I` is then computed per period exactly as before
    (`intensity_from_counts` on `(R, S)` arrays), so every run's `I(n)` is bitwise that of
    the run alone (tested for groups of 1, 3 and 10 runs and several block sizes)."""
    S = N * N + 1
    W = 2 * S * R + 1          # (run, bin, colour) segments, then the padding segment

    def per_block(cnt, a):
        x, y, z, code, rb, yc = a

        def body(i, c):
            xyz, cnt = c
            xyz = exact.period_map_components(*xyz, protocol, 1)
            b = shells.bin_index_below(*xyz, rb, yc, N)
            seg = jnp.where(code == W - 1, W - 1, code + 2 * jnp.where(b < 0, N * N, b))
            return xyz, cnt.at[i * W + seg].add(1, mode="promise_in_bounds")

        xyz, cnt = lax.fori_loop(0, k, body, ((x, y, z), cnt))
        return cnt, xyz

    cnt, xyz = lax.scan(per_block, jnp.zeros(CHUNK * W, jnp.int32), tuple(blocks))
    c = cnt.reshape(CHUNK, W)[:, :-1].reshape(CHUNK, R, S, 2).astype(jnp.float64)

    def one(i, bufs):
        i_buf, l_buf = bufs
        n = c[i, ..., 0] + c[i, ..., 1]
        i_n = jax.vmap(intensity_from_counts)(n[:, :-1], c[i, :, :-1, 1])
        return i_buf.at[i].set(i_n), l_buf.at[i].set(n[:, -1])

    init = (jnp.full((CHUNK, R), jnp.nan, jnp.float64), jnp.zeros((CHUNK, R), jnp.float64))
    i_buf, l_buf = lax.fori_loop(0, k, one, init)
    return xyz, i_buf, l_buf


#: Tracers per block of the CPU kernel (`_chunk`): a block's positions, shell labels and
#: codes (about 44 bytes a tracer, 0.7 MiB) stay in a core's 1 MiB L2 cache through a
#: whole chunk. Unblocked, a study task streamed its 196,000 tracers (9 MB) through memory
#: every period and two workers slowed each other to 0.71-0.87x of their rate alone; the
#: paper's study took 900 s on 2 workers, and takes 330 s blocked
#: (`validation/study/bench_study_paper.json`). Blocks of 4,096 to 16,384 tracers ran at
#: the same rate within the scatter in one scratch comparison: the size is not critical.
CPU_BLOCK = 16_384


def _blocks(n: int) -> tuple[int, int]:
    """`(G, B)`: `G` blocks of `B` tracers for `n` tracers (`G B >= n`, padding under `G`).
    On CPU, as few blocks of at most `CPU_BLOCK` as hold them, of equal size (one run of
    19,600 tracers: 2 blocks of 9,800, no padding); elsewhere one block (a GPU needs every
    tracer in flight at once to fill its cores)."""
    n = max(1, int(n))
    if jax.devices()[0].platform != "cpu":
        return 1, n
    G = -(-n // CPU_BLOCK)
    return G, -(-n // G)


_chunk_jit = jax.jit(_chunk, static_argnames=("N", "R"))
_y_c_jit = jax.jit(shells.y_c)


@functools.partial(jax.jit, static_argnames=("N", "M"))
def seed_unchecked(rbar, eps, N: int = 14, M: int = 10):
    """The compiled seeding every intensity kernel starts from, no input checks (JAX):
    `((x, y, z), gray, I0, left_out0)`, the paper's `N^2 M^2` tracers on shell `rbar`
    (`shells.seed_tracers`) as three coordinate arrays, their colour, and the intensity and
    left-out count of the initial condition. Analyses that must start from bitwise the same
    tracers as `intensity_curve` (the convention study) seed through this function: the
    same formulas compiled inside another program may round a few positions differently."""
    pts, gray = shells.seed_tracers(rbar, eps, N, M)
    i0, l0 = intensity_left(pts, gray, rbar, eps, N)
    return (pts[:, 0], pts[:, 1], pts[:, 2]), gray, i0, l0


def _strong(protocol: Protocol) -> Protocol:
    """The protocol with float64 array leaves (never weakly typed Python floats), so that
    every entry point hits the same compiled kernel."""
    return jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), protocol)


def _runs_per_call(N: int, M: int) -> int:
    """Runs advanced together by one kernel call: as many as fit in `exact.batch_size()`
    points (at least one)."""
    return exact.batch_size(n_per_item=N * N * M * M)


def intensity_curves_unchecked(rbar, protocol: Protocol, periods: int, N: int = 14,
                               M: int = 10, on_chunk=None):
    """`(I, left_out)` (NumPy, shape `(len(rbar), periods + 1)`) of the runs on shells
    `rbar` of one protocol with the exact map, no input checks: the paper's tracers seeded
    on each shell (eps of the protocol's z-rotation), the runs' tracers concatenated and
    advanced together in calls of `CHUNK` periods of the one compiled kernel (at most
    `_runs_per_call` runs per call). A run's curve does not depend on the runs beside it:
    it is bitwise that of the run alone (`intensity_curve_unchecked`). `on_chunk(k)` is
    called after each call with the number of periods done in it (once per group of
    runs)."""
    rbar = np.atleast_1d(np.asarray(rbar, np.float64))
    group = _runs_per_call(int(N), int(M))
    I = np.empty((len(rbar), int(periods) + 1))
    L = np.empty((len(rbar), int(periods) + 1), np.int64)
    for g0 in range(0, len(rbar), group):
        sl = slice(g0, min(g0 + group, len(rbar)))
        I[sl], L[sl] = _curves_group(rbar[sl], protocol, int(periods), int(N), int(M),
                                     on_chunk)
    return I, L


def _curves_group(rbar, protocol, periods, N, M, on_chunk):
    p = _strong(protocol)
    eps = p.eps_z
    R, T, S = len(rbar), N * N * M * M, 2 * (N * N + 1)
    seeds = [seed_unchecked(jnp.asarray(r, jnp.float64), eps, N, M) for r in rbar]
    xyz = [jnp.concatenate([s[0][i] for s in seeds]) for i in range(3)]
    code = jnp.concatenate([jnp.asarray(s[1], jnp.int32) + r * S for r, s in enumerate(seeds)])
    rbar_t = jnp.repeat(jnp.asarray(rbar, jnp.float64), T)
    yc_t = _y_c_jit(rbar_t, eps)
    # cut into G blocks of B tracers; padding: copies of the first tracer, counted nowhere
    G, B = _blocks(R * T)
    pad = G * B - R * T

    def blocked(a, fill):
        return jnp.concatenate([a, jnp.full((pad,), fill, a.dtype)]).reshape(G, B)

    blocks = [*(blocked(a, a[0]) for a in xyz), blocked(code, S * R),
              blocked(rbar_t, rbar_t[0]), blocked(yc_t, yc_t[0])]
    i_out = [np.stack([np.asarray(s[2]) for s in seeds])[None]]
    l_out = [np.stack([np.asarray(s[3]) for s in seeds])[None]]
    done = 0
    while done < periods:
        k = min(CHUNK, periods - done)
        xyz, i_k, l_k = _chunk_jit(tuple(blocks), p, jnp.asarray(k, jnp.int32), N, R)
        blocks[:3] = xyz
        i_out.append(np.asarray(i_k)[:k])
        l_out.append(np.asarray(l_k)[:k])
        done += k
        if on_chunk is not None:
            on_chunk(k)
    return np.concatenate(i_out).T, np.concatenate(l_out).astype(np.int64).T


def intensity_curve_unchecked(rbar, protocol: Protocol, periods: int, N: int = 14,
                              M: int = 10, on_chunk=None):
    """`(I, left_out)` (NumPy, length `periods + 1`) of one run with the exact map, no
    input checks: `intensity_curves_unchecked` on one shell (the one compiled kernel, a
    batch of one run). `on_chunk(k)` is called after each kernel call with the number of
    periods done in it."""
    I, L = intensity_curves_unchecked([rbar], protocol, periods, N, M, on_chunk)
    return I[0], L[0]


def intensity_curve_batch(rbar, protocol: Protocol, periods: int, *, N: int = 14,
                          M: int = 10):
    """Intensity curves `I(0..periods)` of many runs with the exact map (symmetric case).

    A loop over runs of `intensity_curve_unchecked` (the one compiled kernel, so each
    curve is bitwise identical to `intensity_curve` of the same run). No input checks
    (parameter studies check their grids once).

    **Arguments:**

    - `rbar`: shell labels, 1-D array of length `B` (or a scalar, broadcast).
    - `protocol`: a `Protocol` whose fields are arrays of length `B` or scalars
      (broadcast); symmetric (`eps_x` is taken equal to `eps_z`).
    - `periods`, `N`, `M`: Python ints.

    **Returns:** `(I, left_out)`: float64 and int64 NumPy arrays of shape
    `(B, periods + 1)`.
    """
    leaves = [np.atleast_1d(np.asarray(v, np.float64)) for v in
              (rbar, protocol.eps_z, protocol.theta_z, protocol.theta_x)]
    rb, ez, tz, tx = np.broadcast_arrays(*leaves)
    I = np.empty((len(rb), int(periods) + 1))
    L = np.empty((len(rb), int(periods) + 1), np.int64)
    for b in range(len(rb)):
        p = Protocol(ez[b], ez[b], tz[b], tx[b], protocol.order)
        I[b], L[b] = intensity_curve_unchecked(rb[b], p, int(periods), N, M)
    return I, L


# --------------------------------------------------------------------------------------
# Intensity curves: the checked single-run entry point
# --------------------------------------------------------------------------------------


class IntensityCurve(NamedTuple):
    """One intensity curve (NumPy arrays) and how it was computed: the one curve type of
    every measure (the shell measure here, the band measure of `analysis.band`, one row of
    a volume batch through `analysis.volume.VolumeCurve.curve`).

    - `I`: `I(n)`, shape `(periods + 1,)`;
    - `left_out`: tracers in no bin at each sample (in the flowing layer; for the band
      measure also those outside the band; for the volume measure those outside the
      sampling region), shape `(periods + 1,)`;
    - `n_tracers`: tracers in all (`N^2 M^2` on a shell);
    - `rbar`: the seeding shell (`None` for the volume measure), the `protocol`, `N`, `M`,
      and the `method` (its one-line description);
    - the band measure's fields, `None` for the other measures: `width` (the band
      half-width `w`), `outside_band` (the part of `left_out` outside the band of labels
      `rbar +- width`), `floor` (the `I` of a random arrangement of the counted tracers,
      `mean_i 1/n_i` over the non-empty bins: read `I(n)` against it).
    """

    I: np.ndarray
    left_out: np.ndarray
    n_tracers: int
    rbar: float | None
    protocol: Protocol
    N: int
    M: int
    method: str
    width: float | None = None
    outside_band: np.ndarray | None = None
    floor: np.ndarray | None = None

    @property
    def left_out_fraction(self) -> np.ndarray:
        """`left_out / n_tracers` at each sample."""
        return self.left_out / self.n_tracers

    @property
    def outside_fraction(self) -> np.ndarray:
        """`outside_band / n_tracers` at each sample (band measure only)."""
        if self.outside_band is None:
            raise ValueError("outside_fraction: this curve is not of the band measure "
                             "(no outside_band)")
        return self.outside_band / self.n_tracers

    def to_dict(self) -> dict:
        """Plain Python for JSON (the band fields only where they are set)."""
        d = dict(I=self.I.tolist(), left_out=self.left_out.tolist(),
                 n_tracers=self.n_tracers,
                 rbar=None if self.rbar is None else float(self.rbar),
                 protocol=self.protocol.to_dict(), N=self.N, M=self.M, method=self.method)
        if self.width is not None:
            d["width"] = float(self.width)
        for k in ("outside_band", "floor"):
            v = getattr(self, k)
            if v is not None:
                d[k] = np.asarray(v).tolist()
        return d


@functools.partial(jax.jit, static_argnames=("N",))
def _intensity_left_jit(points, gray, rbar, eps, N):
    return intensity_left(points, gray, rbar, eps, N)


def _progress_bar(total, enabled, desc):
    """A tqdm bar on a terminal, lines in a log otherwise (`tumbler_ode.progress`)."""
    return progress.bar(total, desc=desc, unit="period", enabled=enabled)


def check_work(periods: int, N: int, M: int, method: str = "exact",
               allow_large: bool | None = None) -> None:
    """The bound on the work of one shell run (`guard.check_work`): `N^2 M^2` tracers
    (with the map's temporaries, ~8 copies of their coordinates), `2 (N^2 + 1)` bins and
    the curve, `2 periods N^2 M^2` single-rotation maps at `method`'s stated rate."""
    tracers = float(N) ** 2 * float(M) ** 2
    mem = tracers * 24 * 8 + 2 * (float(N) ** 2 + 1) * 16 + (periods + 1) * 16
    guard.check_work(2.0 * periods * tracers, mem,
                     f"intensity_curve of N = {N}, M = {M} ({tracers:.3g} tracers) x "
                     f"{periods} periods", method=method, allow_large=allow_large)


def intensity_curve(rbar, protocol: Protocol, periods: int = 200, *, N: int = 14,
                    M: int = 10, method: Method | str | None = None,
                    progress: bool = False, allow_large: bool | None = None) -> IntensityCurve:
    """Intensity of segregation `I(0..periods)` on shell `rbar` (symmetric protocol).

    **Arguments:**

    - `rbar`: shell label in `(eps, 1)`.
    - `protocol`: a symmetric `Protocol` (`eps_z == eps_x`).
    - `periods`: number of periods `p`; `N`: bins per direction (even `N` gives `I(0) = 1`);
      `M`: tracers per bin and direction.
    - `method`: a `tumbler_ode.methods.Method` or its registry name
      (default: the exact map, streamed through the one compiled kernel); an integrator
      (`Diffrax(...)`, `Scipy(...)`) advances the tracers one period at a time (scipy: very
      slow, for small `N, M`); a failed solve raises `RuntimeError` naming the period.
    - `progress`: show a progress bar (tqdm); the numbers do not depend on it.
    - `allow_large`: run work estimated above `guard.WORK_BUDGET_S` instead of refusing it.

    **Returns:** an `IntensityCurve` (NumPy arrays).

    **Raises:** `ValueError` for an invalid protocol, `rbar`, counts or method;
    `guard.CostError` (a `ValueError` with the estimate), before anything is allocated, for
    tracers or bins that would not fit in memory or work above the budget.
    """
    eps = shells.check_shell_protocol(rbar, protocol, periods)
    periods = model.check_int(periods, "periods", 0)
    N = model.check_int(N, "N", 1)
    M = model.check_int(M, "M", 1)
    m = as_method(method)
    check_work(periods, N, M, m.name, allow_large)
    meta: dict[str, Any] = dict(n_tracers=N * N * M * M, rbar=float(rbar), protocol=protocol,
                                N=N, M=M, method=m.describe())
    bar = _progress_bar(periods, progress, f"I(n) [{m.name}]")
    try:
        if m.is_exact_map and m.options().get("math") == "fast":
            i_c, l_c = intensity_curve_unchecked(
                float(rbar), protocol, periods, N, M,
                on_chunk=None if bar is None else bar.update)
            return IntensityCurve(i_c, l_c, **meta)
        pts, gray = shells.seed_tracers(float(rbar), eps, N, M)
        i0, l0 = _intensity_left_jit(pts, gray, float(rbar), eps, N)
        i_out, l_out = [float(i0)], [int(l0)]
        pts = np.asarray(pts)
        for n in range(periods):
            r = m.period_map(pts, protocol, 1)
            if not np.all(r.success):
                raise RuntimeError(f"{m.describe()}: period {n + 1} failed for "
                                   f"{r.failures} tracers: " + "; ".join(r.messages()[:2]))
            pts = r.points
            i_n, l_n = _intensity_left_jit(jnp.asarray(pts), gray, float(rbar), eps, N)
            i_out.append(float(i_n))
            l_out.append(int(l_n))
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return IntensityCurve(np.asarray(i_out), np.asarray(l_out, dtype=np.int64), **meta)


# --------------------------------------------------------------------------------------
# tau-bias fit
# --------------------------------------------------------------------------------------

#: Statuses of `fit_tau_bias`. A status's position is its integer code in study stores
#: (`store.py`), so new statuses are appended; `FIT_SEVERITY` gives the order of precedence.
FIT_STATUSES = ("invalid", "not_converged", "no_decay", "instant", "poor_fit", "ok",
                "still_decaying", "bias_above_tail")
#: The statuses most severe first: a fit gets the first one whose condition holds.
FIT_SEVERITY = ("invalid", "not_converged", "no_decay", "instant", "bias_above_tail",
                "still_decaying", "poor_fit", "ok")

#: When each status applies: the one wording of the conditions, repeated verbatim in
#: `fit_tau_bias`'s docstring and in docs/MODEL.md's table (tests/test_fit.py checks that).
FIT_CONDITIONS = {
    "invalid": "the curve has NaN/inf values, fewer than 3 samples, or I(0) <= 0 (no fit: "
               "every number is NaN and no other status is given)",
    "not_converged": "the golden-section refinement of tau did not reach a stationary point",
    "no_decay": "tau is beyond the window p, or bias is at its upper bound I(0), or the "
                "curve is constant: the decay is not resolved",
    "instant": "tau < 1 (or at tau_min): the plateau is reached within 1-2 periods",
    "bias_above_tail": "bias exceeds the mean of I over the last 10% of the window by more "
                       "than bias_tol and 3 standard errors of that mean",
    "still_decaying": "over the last 20% of the window the data fall below the fitted curve "
                      "by more than decay_tol and 3 standard errors",
    "poor_fit": "R^2 < r2_min",
    "ok": "none of the above",
}

#: Thresholds of the tail checks of `fit_tau_bias` (intensity units; see its docstring).
TAIL_FRACTION = 0.1    # the tail: the last 10 % of the window
BIAS_TOL = 0.01        # bias above the tail's mean by more than this: "bias_above_tail"
DECAY_FRACTION = 0.2   # the still-decaying check looks at the last 20 % of the window
DECAY_TOL = 0.005      # the data fall below the fit by more than this there: "still_decaying"

_MESSAGES = {
    "ok": "fit ok",
    "invalid": "curve has NaN/inf values or fewer than 3 samples, or I(0) <= 0: no fit",
    "not_converged": "the least-squares refinement did not reach a stationary point",
    "no_decay": "tau exceeds the fit window (or the curve does not decay): the decay is not "
                "resolved, read tau only as a lower bound (longer than the window) and bias "
                "as an extrapolation",
    "instant": "I reaches its plateau within 1-2 periods: tau < 1 is poorly determined "
               "(read it as 'below one period'); bias is reliable",
    "poor_fit": "the exponential ansatz describes the curve poorly (R^2 below r2_min)",
    "bias_above_tail": "the fitted bias lies above the last values of I(n) (by more than "
                       "bias_tol, and 3 standard errors, over the last 10% of the window): "
                       "the curve is already below its fitted plateau, so bias is not the "
                       "asymptote; read it as an upper bound, and tau as the time of the "
                       "early decay only",
    "still_decaying": "I(n) is still falling at the end of the window faster than the fit "
                      "(the data drop below the fitted curve by more than decay_tol, and 3 "
                      "standard errors, over the last 20% of the window): the plateau is not "
                      "reached; bias is an upper bound and tau the early decay only",
}


class TauBiasFit(NamedTuple):
    """Result of `fit_tau_bias` (floats and str for one curve, arrays for several).

    - `tau`: decay time in periods; `bias`: asymptotic intensity;
    - `r2`: coefficient of determination over `n = 0..p`;
    - `rmse`: root-mean-squared error, `sqrt(SSE / (n_samples - 2))` (the standard error
      of Matlab's Curve Fitting Toolbox, which the paper used; two fitted parameters);
    - `status`: the primary status, the first of `FIT_SEVERITY` that applies (`"ok"`
      only when nothing is flagged);
    - `message`: what the primary status means for this fit, followed by the names of the
      other statuses that apply;
    - `flags`: every status that applies, as bits (`1 << FIT_STATUSES.index(name)`; an
      int, or an int64 array); `statuses` decodes them.
    """

    tau: float | np.ndarray
    bias: float | np.ndarray
    r2: float | np.ndarray
    rmse: float | np.ndarray
    status: str | np.ndarray
    message: str | np.ndarray
    flags: int | np.ndarray = 0

    @property
    def statuses(self) -> tuple[str, ...] | list[tuple[str, ...]]:
        """Every status that applies, most severe first (`FIT_SEVERITY` order): a tuple
        for one curve, a list of tuples for several. Its first name is `status`."""
        if np.ndim(self.flags) == 0:
            return fit_statuses(int(self.flags))
        return [fit_statuses(int(f)) for f in np.asarray(self.flags).ravel()]


def fit_statuses(flags: int) -> tuple[str, ...]:
    """The names of the statuses set in `flags` (`TauBiasFit.flags`), in `FIT_SEVERITY`
    order (most severe first)."""
    return tuple(s for s in FIT_SEVERITY if int(flags) >> FIT_STATUSES.index(s) & 1)


def tau_bias_model(n, i0, tau, bias):
    """The ansatz `(I(0) - bias) exp(-n/tau) + bias` (NumPy, broadcasting)."""
    n = np.asarray(n, dtype=np.float64)
    return (i0 - bias) * np.exp(-n / tau) + bias


def _profile_bias(I, i0, e):
    """Best bias for given `exp(-n/tau)` rows `e` (shape `(B, P)`), clipped to `[0, I(0)]`,
    and the sum of squared residuals."""
    a = I - i0[:, None] * e
    v = 1.0 - e
    vv = np.sum(v * v, axis=1)
    b = np.sum(a * v, axis=1) / np.where(vv > 0, vv, 1.0)
    b = np.clip(b, 0.0, i0)
    r = a - b[:, None] * v
    return b, np.sum(r * r, axis=1)


def _fit_curves(I, periods, tau_min, tau_max):
    """`fit_tau_bias`'s input checked: **Returns:** `(curves, one, window, tau_max)`, the
    curves as a 2-D float64 array cut to `n = 0..periods`, whether one curve was given, the
    window `p` and the upper bound of tau (default 100 x the window)."""
    if isinstance(I, str | bytes | bool | np.bool_):
        raise ValueError(f"I must be a curve of numbers I(0..p), got {I!r}")
    try:
        arr = np.asarray(I, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError("I must be a curve of numbers I(0..p) (1-D) or several (2-D), got "
                         f"{type(I).__name__}") from None
    one = arr.ndim == 1
    if arr.ndim not in (1, 2):
        raise ValueError(f"I must be 1-D or 2-D, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"I is empty (shape {arr.shape}): a fit needs a curve I(0..p) "
                         "with p >= 2")
    arr = np.atleast_2d(arr)
    if periods is not None:
        periods = model.check_int(periods, "periods", 0)
        if periods + 1 > arr.shape[1]:
            raise ValueError(f"periods={periods} but the curve has {arr.shape[1]} samples")
        arr = arr[:, : periods + 1]
    window = max(arr.shape[1] - 1, 1)
    if tau_max is None:
        tau_max = 100.0 * window
    if not (0 < tau_min < tau_max):
        raise ValueError(f"need 0 < tau_min < tau_max, got {tau_min!r}, {tau_max!r}")
    return arr, one, window, tau_max


def _grid_search(data, i0, n, lg):
    """The index into the log-tau grid `lg` of the least profile SSE of each curve (the
    expanded SSE via one matrix product)."""
    E = np.exp(-n[None, :] / np.exp(lg)[:, None])  # (G, P)
    V = 1.0 - E
    IE, IV, II = data @ E.T, data @ V.T, np.sum(data * data, axis=1)
    EE, EV, VV = np.sum(E * E, 1), np.sum(E * V, 1), np.sum(V * V, 1)
    av = IV - i0[:, None] * EV[None, :]
    aa = II[:, None] - 2 * i0[:, None] * IE + (i0 * i0)[:, None] * EE[None, :]
    bg = np.clip(av / VV[None, :], 0.0, i0[:, None])
    sse_g = aa - 2 * bg * av + bg * bg * VV[None, :]
    return np.argmin(sse_g, axis=1)


def _golden_refine(sse_at, lg, k):
    """Golden-section refinement of the profile SSE(log tau) in the grid cells next to
    `lg[k]`. **Returns:** log tau of each curve, the best of the bracket's ends, its inner
    points and the grid point."""
    lo = lg[np.maximum(k - 1, 0)]
    hi = lg[np.minimum(k + 1, len(lg) - 1)]
    g = (np.sqrt(5.0) - 1.0) / 2.0
    c, d = hi - g * (hi - lo), lo + g * (hi - lo)
    fc, fd = sse_at(c)[1], sse_at(d)[1]
    for _ in range(50):
        left = fc < fd  # keep [lo, d] (else [c, hi]); one new evaluation per iteration
        lo, hi = np.where(left, lo, c), np.where(left, d, hi)
        c, d = np.where(left, hi - g * (hi - lo), d), np.where(left, c, lo + g * (hi - lo))
        f_new = sse_at(np.where(left, c, d))[1]
        fc, fd = np.where(left, f_new, fd), np.where(left, fc, f_new)
    cand = np.stack([lo, hi, c, d, lg[k]], axis=1)
    sse_cand = np.stack([sse_at(cand[:, j])[1] for j in range(cand.shape[1])], axis=1)
    best = np.argmin(sse_cand, axis=1)
    return cand[np.arange(len(k)), best]


def _tail_flags(data, n, i0, tau, bias, window, bias_tol, decay_tol):
    """The tail checks of the fit against the data at the end of the window.
    **Returns:** `(bias_above_tail, still_decaying)`, boolean per curve."""
    k_t = max(3, int(np.ceil(TAIL_FRACTION * window)))
    tail = data[:, -k_t:]
    tail_se = tail.std(axis=1, ddof=1) / np.sqrt(k_t)
    above = bias - tail.mean(axis=1)
    bias_above = (above > bias_tol) & (above > 3 * tail_se)
    k_d = max(5, int(np.ceil(DECAY_FRACTION * window)) + 1)
    nd = n[-k_d:] - n[-k_d:].mean()
    fitted = tau_bias_model(n[None, -k_d:], i0[:, None], tau[:, None], bias[:, None])
    res = data[:, -k_d:] - fitted
    slope = (res @ nd) / np.sum(nd * nd)
    resid = res - res.mean(axis=1, keepdims=True) - slope[:, None] * nd[None, :]
    slope_se = np.sqrt(np.sum(resid ** 2, axis=1) / max(k_d - 2, 1) / np.sum(nd * nd))
    drop = -slope * (nd[-1] - nd[0])
    decaying = (drop > decay_tol) & (-slope > 3 * slope_se)
    return bias_above, decaying


def _fit_flags(applies, valid):
    """The status bits of each curve from `applies` (status name -> boolean per curve; only
    `"invalid"` counts for an invalid curve), `"ok"` where none is set. **Returns:**
    `(flags, status)`, the bits and the most severe status (`FIT_SEVERITY`)."""
    flags = np.zeros(len(valid), np.int64)
    for name, cond in applies.items():
        flags |= np.where(cond & valid if name != "invalid" else cond,
                          1 << FIT_STATUSES.index(name), 0)
    flags[flags == 0] = 1 << FIT_STATUSES.index("ok")
    status = np.full(len(valid), "ok", dtype=object)
    for name in reversed(FIT_SEVERITY):  # the most severe that applies is written last
        status[(flags >> FIT_STATUSES.index(name) & 1).astype(bool)] = name
    return flags, status


def fit_tau_bias(I, periods: int | None = None, *, tau_min: float = 0.05,
                 tau_max: float | None = None, r2_min: float = 0.8,
                 grid_points: int = 400, bias_tol: float = BIAS_TOL,
                 decay_tol: float = DECAY_TOL) -> TauBiasFit:
    """Least-squares fit of `I(n) ~ (I(0) - bias) exp(-n/tau) + bias` over `n = 0..p`.

    Bounded: `tau in [tau_min, tau_max]`, `bias in [0, I(0)]`; `I(0)` is the curve's first
    value. The fit is separable (for fixed `tau` the best `bias` is a clipped linear
    least-squares solution), so `tau` is found by a global search on a log grid followed by
    golden-section refinement of the profile: no starting value can trap it in a local
    minimum. Vectorised over curves (a 2-D `I` of shape `(B, P)` costs about one `B x P x
    grid` matrix product).

    Every status that applies is reported (`TauBiasFit.flags`, `.statuses`); `status` is
    the first of them in this order of precedence (`FIT_SEVERITY`), and the numbers of a
    flagged fit are kept, so the caller decides:

    - `"invalid"`: the curve has NaN/inf values, fewer than 3 samples, or I(0) <= 0 (no
      fit: every number is NaN and no other status is given)
    - `"not_converged"`: the golden-section refinement of tau did not reach a stationary
      point
    - `"no_decay"`: tau is beyond the window p, or bias is at its upper bound I(0), or the
      curve is constant: the decay is not resolved
    - `"instant"`: tau < 1 (or at tau_min): the plateau is reached within 1-2 periods
    - `"bias_above_tail"`: bias exceeds the mean of I over the last 10% of the window by
      more than bias_tol and 3 standard errors of that mean
    - `"still_decaying"`: over the last 20% of the window the data fall below the fitted
      curve by more than decay_tol and 3 standard errors
    - `"poor_fit"`: R^2 < r2_min
    - `"ok"`: none of the above

    (The same list, word for word, is `FIT_CONDITIONS` and the table in docs/MODEL.md.)
    The tail checks in detail: the tail is the last 10% of the window (`TAIL_FRACTION`, at
    least 3 samples); default `bias_tol = 0.01`, the intensity of a random mixture at the
    paper's resolution (`1/M^2`, `M = 10`) and about 5x the period-to-period scatter of I
    on a plateau there (~0.002). The decay check fits the least-squares slope of the
    residual `I(n) - fit(n)` over the last 20% of the window (`DECAY_FRACTION`, at least 5
    samples); its drop over that span must be below `-decay_tol` and more than 3 standard
    errors from 0. Default `decay_tol = 0.005` (half of `bias_tol`; the standard error of
    that drop is ~0.001 at the paper's resolution). A resolved exponential decay (even one
    still falling at the end, `tau` < window) is not flagged: the fit falls with it.

    **Arguments:**

    - `I`: one curve `I(0..p)` (1-D) or several (2-D, one per row).
    - `periods`: fit only `n = 0..periods` (default: the whole curve).
    - `tau_min`, `tau_max`: bounds of `tau` (default `tau_max`: 100 x the window).
    - `r2_min`: below this `R^2` a fit is flagged `"poor_fit"`.
    - `grid_points`: size of the global log-grid search.
    - `bias_tol`, `decay_tol`: thresholds of the tail checks (intensity units, above).

    **Returns:** a `TauBiasFit` (scalars for a 1-D `I`, arrays of shape `(B,)` for 2-D).
    """
    arr, one, window, tau_max = _fit_curves(I, periods, tau_min, tau_max)
    B, P = arr.shape
    n = np.arange(P, dtype=np.float64)
    valid = np.isfinite(arr).all(axis=1) & (P >= 3) & (arr[:, 0] > 0)
    data = np.where(valid[:, None], arr, 0.5)
    i0 = data[:, 0]

    def sse_at(lt):
        return _profile_bias(data, i0, np.exp(-n[None, :] / np.exp(lt)[:, None]))

    # Global search on a log grid of tau, then golden-section refinement.
    lg = np.linspace(np.log(tau_min), np.log(tau_max), grid_points)
    lt = _golden_refine(sse_at, lg, _grid_search(data, i0, n, lg))
    bias, sse = sse_at(lt)
    tau = np.exp(lt)

    # Stationarity check: a small step either way must not lower the SSE (up to rounding).
    scale = np.maximum(sse, 1e-300) * 1e-9 + 1e-28 * P
    at_lo, at_hi = lt <= lg[0] + 1e-12, lt >= lg[-1] - 1e-12
    s_minus = sse_at(np.maximum(lt - 1e-4, lg[0]))[1]
    s_plus = sse_at(np.minimum(lt + 1e-4, lg[-1]))[1]
    stationary = (s_minus >= sse - scale) & (s_plus >= sse - scale)
    finite = np.isfinite(sse) & np.isfinite(tau) & np.isfinite(bias)

    sst = np.sum((data - data.mean(axis=1, keepdims=True)) ** 2, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        r2 = np.where(sst > 0, 1.0 - sse / np.where(sst > 0, sst, 1.0), np.nan)
    rmse = np.sqrt(sse / max(P - 2, 1))
    bias_above, decaying = _tail_flags(data, n, i0, tau, bias, window, bias_tol, decay_tol)

    flat = bias >= i0 * (1 - 1e-9)  # the model is the constant I(0): any tau fits alike
    instant = ((tau < 1.0) | at_lo) & ~flat
    tau = np.where(flat, tau_max, tau)
    no_decay = (tau > window) | at_hi | flat | ~(sst > 0)
    flags, status = _fit_flags(
        {"invalid": ~valid, "not_converged": ~(stationary & finite), "no_decay": no_decay,
         "instant": instant, "bias_above_tail": bias_above, "still_decaying": decaying,
         "poor_fit": r2 < r2_min}, valid)
    for a in (tau, bias, r2, rmse):
        a[~valid] = np.nan
    message = np.array([_message(int(f)) for f in flags], dtype=object)
    if one:
        return TauBiasFit(float(tau[0]), float(bias[0]), float(r2[0]), float(rmse[0]),
                          str(status[0]), str(message[0]), int(flags[0]))
    return TauBiasFit(tau, bias, r2, rmse, status.astype(str), message.astype(str), flags)


def _message(flags: int) -> str:
    """The primary status's message, then the other statuses that apply."""
    first, *others = fit_statuses(flags)
    if not others:
        return _MESSAGES[first]
    return _MESSAGES[first] + "".join(f"; also {s.replace('_', ' ')} ({_MESSAGES[s]})"
                                      for s in others)
