"""Never silently wrong: every integrated result is within its bound or flagged as failed.

Domain: every hard-place category (`tumbler_ode.core.hard_places`: free surface, layer ends,
near-wall orbits, the wall circle and its corners, the orbit centre, grazing orbits, poles)
and random points uniform in the half ball; eps in `EPS` (0.01 ... 0.99, the layer filling
nearly the whole section at the top end); one rotation by theta in `THETAS` (3, 30, 100 rad);
both axes; every adaptive diffrax solver (Tsit5, Dopri5, Dopri8, Kvaerno5, Bosh3) with event
location at rtol 1e-4 ... 1e-12 and atol = rtol or rtol/1e4; and the scipy baseline
(`tumbler_ode.integrators.scipy_ivp`, DOP853 and RK45) on a subsample; each result against
the exact map. Plus per-rotation checks of non-symmetric blinking protocols
(`eps_z != eps_x`) over 20 periods: at every rotation the integrator and the exact map are
fed the same point (the exact image of the previous rotation), so that chaos does not mask
an error.

A result is **silent** when it reports success and its error exceeds the stated bound
`30 sqrt(max(rtol, atol)) (1 + theta/pi) / sqrt(1 - eps^2)` (`result.error_bound`;
docs/MODEL.md, "Integrators at the hard places", argues each factor).

Sampling (full mode): a covering design. Every `(solver, rtol, atol)` pair of `COMBOS` (50)
meets every eps of `EPS` once, in one batch of `n_cat` points per category (all categories in
one call, 16 each: 128 points, the integrator's padded batch, so the points cost nothing
extra); pair `j` at eps index `k` gets the theta `THETAS[(j + k) % 3]` and the axis
`AXES[(j + k) % 2]`. Eight consecutive `k` cover every residue mod 3, so every pair meets
every theta and both axes, and every (eps, theta) cell meets pairs of every solver and
tolerance, both axes. With the cost ceilings below: 378 batches, 48,384 rotations.

Cost ceilings (`COST_PATTERNS`, argued here, reported as known limitations). The cost of a
batch is that of its slowest point (the batch runs in lockstep), about (segments) x (steps a
segment): a rotation by theta has up to `2 theta/(eps pi)` segments (orbits near the orbit
centre have period ~`eps pi`), and at the wall corners a solver's steps shrink to resolve
the square-root singularity of the field, the more so the tighter the tolerance (the
controller's atol is at least rtol/100, `diffrax_ivp.ATOL_FLOOR`: below it the error estimate
of a coordinate near 0 at a corner is float64 rounding) and the lower the order.
Measured here (one 128-point batch, 2 shared cores, load 1-9): Tsit5 rtol = atol = 1e-8 at
eps 0.01, theta 100: 0.3 s, rtol 1e-12, atol 1e-16 there: 27 s, Dopri5 at that pair: over
150 s; Bosh3 rtol 1e-12 at eps 0.01, theta 3: 31 s, at eps 0.5, theta 100: 58 s; Kvaerno5
(implicit: its Newton iteration needs the field's Jacobian, unbounded at the corners, so it
creeps up to them) at eps 0.01, theta 100: 80-90 s at every rtol from 1e-4 to 1e-8, at rtol
1e-12 at eps 0.01, theta 3: 150 s, at eps 0.95, theta 30 and eps 0.99, theta 100: over 150
s each. So:

- `"thick"` (Bosh3 at rtol <= 1e-10; Kvaerno5 at rtol 1e-4 ... 1e-8; Tsit5, Dopri5, Dopri8
  at rtol <= 1e-10 with atol = rtol/1e4): theta 3 at every eps up to 0.9, theta 30 at eps
  0.95, theta 100 at eps 0.99 (committed ceiling theta/eps <= 300; every eps and every
  theta still met: the long rotations where the layer is thick and a rotation has the
  fewest segments);
- `"short"` (Kvaerno5 at rtol <= 1e-10): theta 3 only, each pair at the 2-3 eps of
  `SHORT_EPS`, the four pairs together at every eps. The known limitation (committed
  ceilings `SHORT_THETA_MAX = 3`, at least 2 eps a pair): a batch takes 110-170 s at any
  eps (measured in this sweep), its long rotations over 150 s, so the 32 batches of the
  full design would cost more than the whole rest of the sweep. At these tolerances
  Kvaerno5 also runs out of steps (`MAX_STEPS` in one segment, code 1) on orbits that
  reach a wall corner, and at rtol 1e-8 its flagged label drift there (code 110): a known
  limitation with its own committed ceiling (`KVAERNO5_TIGHT_CEILING`), never silent.

The long rotations on thin layers (theta 30 and 100 at eps <= 0.9) are met by the other 30
pairs (Tsit5, Dopri5, Dopri8 at atol = rtol or rtol >= 1e-8, Bosh3 at rtol >= 1e-8), about
10 batches in each such cell. Kvaerno5's long rotations on thin layers are not swept: the
silent results it gave there (rtol 1e-8, theta 100, eps 0.01 and 0.5, before the shear
term of the error estimate) are checked by `tests/test_diffrax_ivp.py` (slow) and were
remeasured on 128-point batches (0 silent, 0 failed).

The full run farms the batches out to `workers` processes (2: the machine's two cores),
the costliest first; every batch is the same call whichever process runs it, so the
records do not depend on the split. Each batch's records are kept under
`OUT/cache/val_never_silent/`, keyed by the batch and a hash of the integrator and model
sources (`_code_key`): a run that stopped, or a rerun after a change of this script's
checks or tables, reuses them; a change of the integrators or the model reruns all.
Quick mode: eps 0.15 and 0.99, theta 3 and 30, both axes, Tsit5 at four tolerance pairs,
in this process, without the cache.

Checks:

- silent results: 0 in every category, for every solver, tolerance, eps and theta;
- failures where the forward solution is unique (`hard_places.WELL_POSED`) at rtol <= 1e-8: 0;
- failures at the degenerate places (`hard_places.DEGENERATE`) only flagged, their rate
  under a committed ceiling (`CEILINGS`, argued beside it);
- the protocol runs: 0 silent, 0 failures at rtol <= 1e-8 on random points, and
  `period_map` over one period equal to its rotations chained;
- the error constant: percentiles of error / (bound / 30) over all successful rotations.

Usage: `python validation/val_never_silent.py [--quick | --full] [--out DIR]`
"""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
import tempfile
import time
from itertools import product
from pathlib import Path

import harness as V
import numpy as np

import tumbler_ode  # (float64; `_code_key` hashes its sources)
from tumbler_ode.core import exact, hard_places
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators import diffrax_ivp as integrate
from tumbler_ode.integrators import scipy_ivp as reference
from tumbler_ode.integrators.result import BOUND_FACTOR, error_bound

NAME = "val_never_silent"
TITLE = "Never silently wrong: integrated results at every hard place, flagged or in bound"

EPS = (0.01, 0.05, 0.15, 0.5, 0.7, 0.9, 0.95, 0.99)
THETAS = (3.0, 30.0, 100.0)
AXES = ("z", "x")
SOLVERS = ("tsit5", "dopri5", "dopri8", "kvaerno5", "bosh3")
RTOLS = (1e-4, 1e-6, 1e-8, 1e-10, 1e-12)
#: (solver, rtol, atol): every adaptive solver at every rtol, atol = rtol and rtol/1e4.
COMBOS = tuple((s, r, a) for r, s in product(RTOLS, SOLVERS) for a in (r, r * 1e-4))
#: Percentiles of error / (bound / BOUND_FACTOR), the error constant C of
#: `error <= C sqrt(tol) (1 + theta/pi) / sqrt(1 - eps^2)`, over large samples.
PERCENTILES = (50, 90, 99, 99.9, 100)
#: Non-symmetric protocols of the per-rotation check: (eps_z, eps_x, theta_z, theta_x).
PROTOCOLS = ((0.15, 0.5, 3.0, 1.2), (0.99, 0.05, 2.0, 4.5), (0.7, 0.3, 30.0, 10.0))

#: Which (eps, theta) cells a pair meets (module docstring, "Cost ceilings"): `"all"`:
#: theta `THETAS[(j + k) % 3]` at eps index `k` (pair index `j`); `"thick"`: theta 3 up to
#: eps 0.9, 30 at eps 0.95, 100 at eps 0.99; `"short"`: theta 3 at every eps.
COST_PATTERNS = {"thick": lambda s, r, a: (s == "bosh3" and r <= 1e-10)
                 or (s == "kvaerno5" and r >= 1e-8)
                 or (s in ("tsit5", "dopri5", "dopri8") and r <= 1e-10 and a < r),
                 "short": lambda s, r, a: s == "kvaerno5" and r <= 1e-10}
#: The eps (indices into `EPS`) that each `"short"` pair meets, at theta 3: together the
#: four pairs meet every eps, each pair two or three.
SHORT_EPS = {("kvaerno5", 1e-10, 1e-10): (2, 6), ("kvaerno5", 1e-10, 1e-10 * 1e-4): (0, 5),
             ("kvaerno5", 1e-12, 1e-12): (0, 1, 3), ("kvaerno5", 1e-12, 1e-12 * 1e-4): (0, 4, 7)}
#: The committed ceiling of the known coverage limitation: the largest theta met by the
#: `"short"` pairs.
SHORT_THETA_MAX = 3.0
#: Kvaerno5 at rtol <= 1e-8 on the well-posed categories: the committed ceiling of its
#: failure rate (all flagged). Its Newton iteration needs the field's Jacobian,
#: `du'/du = -u/(eps sqrt(1 - u^2))`, unbounded at the wall corners, so near a corner its
#: steps shrink and its embedded error estimate is unreliable: at rtol 1e-8 the label of
#: orbits through the corners drifts one way, ~1e-6 a period, the phase error grows every
#: period and the in-loop error estimate's shear term flags the rotation (code 110; before
#: it these were silent, up to 1.6x the bound); at rtol <= 1e-10 the steps shrink until a
#: segment's step budget is spent (code 1, `diffrax_ivp.MAX_STEPS`). The explicit solvers
#: cross the corners in a few steps and are held to 0 failures. Tighter Newton solves do not
#: help (VeryChord with kappa 1e-4 and 20 iterations, or full Newton: the same code-110
#: points); the controller's atol floor (`diffrax_ivp.ATOL_FLOOR`) removed the failures at
#: rtol 1e-10 / atol 1e-14. Measured in the full run: 92 of 2080 (0.044; 149 before the
#: floor); the ceiling is about three times that.
KVAERNO5_TIGHT_CEILING = 0.15
KNOWN_KVAERNO5 = (
    "Kvaerno5 at rtol <= 1e-8 at the wall corners: label drift flagged by the error "
    "estimate (code 110) or out of steps (code 1, MAX_STEPS in one segment); its Newton "
    "iteration needs the field's Jacobian, unbounded there (see KVAERNO5_TIGHT_CEILING in "
    "validation/val_never_silent.py); flagged, never silent")
KNOWN_COST = (
    "cost ceiling of the sweep (see 'Cost ceilings' in validation/val_never_silent.py): "
    "Kvaerno5 at rtol <= 1e-10 is swept at theta 3 only, each pair at 2-3 eps (the four "
    "together at every eps); a 128-point batch takes 110-170 s at any eps, its long "
    "rotations over 150 s (its Newton iteration needs the field's Jacobian, unbounded at "
    "the wall corners)")

#: Failure-rate ceilings at the degenerate places (fraction of that category's rotations),
#: about 3x the full run's measured rates, so that the quick run's smaller sample stays
#: under them. Why they can fail: the orbit centre `(0, -eps L)` is a stagnation point of
#: the layer field on the boundary and its nearby orbits cross the boundary tangentially
#: (orbits smaller than a tenth of the bound are returned as the fixed point, see
#: `diffrax_ivp.FIXED_FRACTION`); grazing orbits cross it at an angle
#: ~sqrt(rho/(eps L) - 1), so the crossing time is ill-conditioned and a coarse step can
#: leave the orbit (caught by the label, passage-time and error-estimate checks); the wall
#: circle passes through both corners, where the layer field is not Lipschitz.
CEILINGS = {"orbit centre": 0.05, "grazing": 0.05, "wall circle": 0.05}
KNOWN_DEGENERATE = (
    "degenerate place of the field (see CEILINGS in validation/val_never_silent.py): "
    "orbit centre = stagnation point on the boundary, grazing orbit = tangential "
    "crossing, wall circle = non-Lipschitz corners; failures there are flagged")


def _config(mode):
    if mode == "quick":
        return dict(eps=(0.15, 0.99), thetas=(3.0, 30.0), axes=AXES, n_cat=16,
                    combos=(("tsit5", 1e-8, 1e-8), ("tsit5", 1e-6, 1e-10),
                            ("tsit5", 1e-10, 1e-10), ("tsit5", 1e-4, 1e-8)),
                    scipy=("DOP853",), n_scipy=1, scipy_max=200.0, periods=4, n_proto=16,
                    design="cells", workers=1,
                    protocols=PROTOCOLS[:1], proto_combos=(("tsit5", 1e-8, 1e-8),))
    # full: the covering design of the module docstring (400 batches of 128 points), the
    # scipy baseline (a Python loop, ~1 ms a segment) on one point per category in each
    # (eps, theta) cell with theta/eps <= scipy_max, the protocols over 20 periods.
    return dict(eps=EPS, thetas=THETAS, axes=AXES, design="cover", n_cat=16,
                combos=COMBOS, workers=2,
                scipy=("DOP853", "RK45"), n_scipy=1, scipy_max=2000.0, periods=20,
                n_proto=32, protocols=PROTOCOLS,
                proto_combos=(("tsit5", 1e-8, 1e-8), ("dopri8", 1e-10, 1e-12)))


def _pattern(combo):
    for name, costly in COST_PATTERNS.items():
        if costly(*combo):
            return name
    return "all"


def _theta_index(pattern, j, k, n_eps):
    if pattern == "short":
        return 0
    if pattern == "thick":
        return max(0, k - (n_eps - 3))   # ..., 3, 3, 30 (eps 0.95), 100 (eps 0.99)
    return (j + k) % 3


def tasks(cfg):
    """The batches of the sweep: `(solver, rtol, atol, eps, theta, axis, seed)`. Full mode
    (`design="cover"`): every pair meets every eps once (module docstring); quick mode:
    every cell `eps x theta x axis` once, the pair cycling over `combos`."""
    eps_l, th, ax, combos = cfg["eps"], cfg["thetas"], cfg["axes"], cfg["combos"]
    out = []
    if cfg["design"] == "cover":
        for j, combo in enumerate(combos):
            pat = _pattern(combo)
            for k, eps in enumerate(eps_l):
                if pat == "short" and k not in SHORT_EPS[combo]:
                    continue
                t = th[_theta_index(pat, j, k, len(eps_l))]
                out.append((*combo, eps, t, ax[(j + k) % 2], 1000 * j + k))
        return out
    cells = [(e, t, a) for e, t in product(eps_l, th) for a in ax]
    for i, (eps, theta, axis) in enumerate(cells):
        out.append((*combos[(i * 11) % len(combos)], eps, theta, axis, i))
    return out


def _cost_guess(task):
    # the order of the work (costliest first): segments x steps a segment, roughly
    solver, rtol, atol, eps, theta = task[:5]
    per = {"kvaerno5": 30.0, "bosh3": 3.0}.get(solver, 1.0)
    return per * theta / eps ** 0.7 * max(rtol, atol) ** -0.25 * (2.0 if atol < rtol else 1.0)


def _code_key() -> str:
    """A hash of the sources a batch's records depend on (the package's integrators and
    core model, and this script's `_batch` and `_measure`)."""
    import inspect

    root = Path(tumbler_ode.__file__).resolve().parent
    h = hashlib.sha1()
    for f in sorted((root / "integrators").glob("*.py")) + sorted((root / "core").glob("*.py")):
        h.update(f.read_bytes())
    for fn in (_batch, _measure):
        h.update(inspect.getsource(fn).encode())
    return h.hexdigest()[:16]


def _cache_file(cache, task, n_cat):
    key = hashlib.sha1(json.dumps([list(task), n_cat, _code_key()]).encode()).hexdigest()
    return Path(cache) / f"{key[:20]}.json"


def _run_tasks(ts, n_cat, log=None, cache=None):
    recs = []
    t0 = time.perf_counter()
    for task in V.sweep(ts, "val_never_silent: batches", unit="batch"):
        solver, rtol, atol, eps, theta, axis, seed = task
        f = _cache_file(cache, task, n_cat) if cache is not None else None
        if f is not None and f.exists():
            recs += [tuple(r) for r in json.loads(f.read_text())]
            continue
        p, cats = _batch(eps, axis, n_cat, seed=seed)
        t1 = time.perf_counter()
        ok, ratio = _measure("diffrax", solver, rtol, atol, p, axis, eps, theta)
        new = [("diffrax", solver, rtol, atol, str(c), eps, theta, axis, bool(s), float(q))
               for c, s, q in zip(cats, ok, ratio, strict=True)]
        recs += new
        if f is not None:
            f.parent.mkdir(parents=True, exist_ok=True)
            f.write_text(json.dumps(new))
        if log is not None:
            log(f"  [{time.perf_counter() - t0:6.0f} s] eps {eps} theta {theta:g} {axis}: "
                f"{solver} rtol {rtol:g} atol {atol:g}: {int((~ok).sum())} failed, worst "
                f"{np.max(ratio[ok]) if ok.any() else 0:.3g} of the bound "
                f"({time.perf_counter() - t1:.1f} s)")
    return recs


def _worker(argv):
    """`val_never_silent.py --worker TASKS.json OUT.json`: run a share of the batches."""
    tin, tout = Path(argv[0]), Path(argv[1])
    job = json.loads(tin.read_text())
    recs = _run_tasks([tuple(t) for t in job["tasks"]], job["n_cat"],
                      lambda m: print(m, file=sys.stderr, flush=True), job["cache"])
    tout.write_text(json.dumps(recs))
    return 0


def _run_parallel(ts, n_cat, workers, log, cache):
    """Run the batches `ts` in `workers` processes of this script (`--worker`), the
    costliest first (`_cost_guess`), dealt round-robin from the sorted list; the records in
    the order of `ts`."""
    order = sorted(range(len(ts)), key=lambda i: -_cost_guess(ts[i]))
    shares = [order[w::workers] for w in range(workers)]
    per_batch = len(hard_places.CATEGORIES) * n_cat
    by_task = {}
    with tempfile.TemporaryDirectory(prefix="never_silent_") as d:
        procs = []
        for w, share in enumerate(shares):
            tin, tout = Path(d) / f"in{w}.json", Path(d) / f"out{w}.json"
            tin.write_text(json.dumps(dict(tasks=[ts[i] for i in share], n_cat=n_cat,
                                           cache=str(cache))))
            procs.append((subprocess.Popen([sys.executable, str(Path(__file__).resolve()),
                                            "--worker", str(tin), str(tout)]), share, tout))
        for proc, share, tout in procs:
            if proc.wait() != 0:
                raise RuntimeError(f"a sweep worker failed (exit {proc.returncode})")
            recs = json.loads(tout.read_text())
            for k, i in enumerate(share):
                by_task[i] = [tuple(r) for r in recs[k * per_batch:(k + 1) * per_batch]]
    log(f"  {len(ts)} batches in {workers} processes")
    return [r for i in range(len(ts)) for r in by_task[i]]


def _batch(eps, axis, n_cat, seed):
    pts, cats = [], []
    for k, cat in enumerate(hard_places.CATEGORIES):
        pts.append(hard_places.sample(cat, n_cat, eps, axis, seed=seed * 101 + k))
        cats += [cat] * n_cat
    return np.concatenate(pts), np.array(cats)


def _measure(kind, solver, rtol, atol, p, axis, eps, theta):
    """`(success, error / bound)` of one rotation of `p` against the exact map."""
    if kind == "scipy":
        st = reference.rotate_with_stats(p, axis, eps, theta, method=solver, rtol=rtol,
                                         atol=atol, raise_on_failure=False)
    else:
        st = integrate.rotate_with_stats(p, axis, eps, theta, solver=solver, rtol=rtol,
                                         atol=atol, raise_on_failure=False)
    err = np.linalg.norm(st.points - np.asarray(exact.rotate(p, axis, eps, theta)), axis=-1)
    return st.success, err / error_bound(max(rtol, atol), theta, eps)


def sweep(cfg, log=lambda m: print(m, file=sys.stderr, flush=True), cache=None):
    """Records `(kind, solver, rtol, atol, category, eps, theta, axis, success, ratio)`,
    one per rotation (`ratio` = error / bound); the diffrax batches' records kept in and
    reused from the folder `cache` (None: none)."""
    ts = tasks(cfg)
    if cfg.get("workers", 1) > 1:
        recs = _run_parallel(ts, cfg["n_cat"], cfg["workers"], log, cache)
    else:
        recs = _run_tasks(ts, cfg["n_cat"], log, cache)
    # the scipy baseline: every (eps, theta) cell, the axis alternating
    cells = [(e, t, cfg["axes"][k % 2]) for k, (e, t) in
             enumerate(product(cfg["eps"], cfg["thetas"]))]
    for i, (eps, theta, axis) in enumerate(cells):
        if theta / eps > cfg["scipy_max"]:
            continue
        method = cfg["scipy"][i % len(cfg["scipy"])]
        rtol = (1e-6, 1e-8, 1e-10)[i % 3]
        atol = rtol if i % 2 else rtol * 1e-4
        p, cats = _batch(eps, axis, cfg["n_scipy"], seed=77 + i)
        ok, ratio = _measure("scipy", method, rtol, atol, p, axis, eps, theta)
        recs += [("scipy", "scipy " + method, rtol, atol, c, eps, theta, axis, s, q)
                 for c, s, q in zip(cats, ok, ratio, strict=True)]
    return recs


def protocol_runs(cfg):
    """Per-rotation checks of `period_map`'s rotations on non-symmetric protocols: rows
    `(protocol, solver, rtol, atol, rotations, failures, silent, worst, chained_equal)`."""
    rows = []
    for (ez, ex, tz, tx), (solver, rtol, atol) in V.sweep(
            list(product(cfg["protocols"], cfg["proto_combos"])), "val_never_silent: protocols",
            unit="run"):
        proto = Protocol(eps_z=ez, eps_x=ex, theta_z=tz, theta_x=tx)
        p = hard_places.sample("random", cfg["n_proto"], ez, "z", seed=5)
        kw = dict(solver=solver, rtol=rtol, atol=atol, raise_on_failure=False)
        # period_map is its rotations chained (the same compiled rotation)
        one = integrate.period_map_with_stats(p, proto, 1, **kw)
        q = p
        for axis, eps, theta in proto.steps():
            q = integrate.rotate_with_stats(q, axis, float(eps), float(theta), **kw).points
        chained = bool(np.array_equal(one.points, q, equal_nan=True))
        n = nf = ns = 0
        worst = 0.0
        cur = p
        for _ in range(cfg["periods"]):
            for axis, eps, theta in proto.steps():
                eps, theta = float(eps), float(theta)
                ok, ratio = _measure("diffrax", solver, rtol, atol, cur, axis, eps, theta)
                n, nf = n + len(ok), nf + int((~ok).sum())
                ns += int((ok & ~(ratio <= 1.0)).sum())
                worst = max(worst, float(np.max(ratio[ok])) if ok.any() else 0.0)
                cur = np.asarray(exact.rotate(cur, axis, eps, theta))  # the same point
        rows.append(dict(protocol=f"eps_z {ez}, eps_x {ex}, theta_z {tz:g}, theta_x {tx:g}",
                         solver=solver, rtol=rtol, atol=atol, n=n, failures=nf, silent=ns,
                         worst=worst, chained=chained))
    return rows


def _coverage_checks(dx, cfg):
    """Every pair meets every eps, every theta and both axes (the covering design); the
    `"short"` pairs meet theta <= SHORT_THETA_MAX only (a known limitation)."""
    met = _group(dx, lambda r: (r[1], r[2], r[3]))
    out = []
    for pat in ("all", "thick", "short"):
        pairs = [c for c in cfg["combos"] if _pattern(c) == pat]
        if not pairs:
            continue
        thetas = set(cfg["thetas"]) if pat != "short" else {
            t for t in cfg["thetas"] if t <= SHORT_THETA_MAX}
        missing = [f"{s} {r:g}/{a:g}" for s, r, a in pairs
                   if ({x[5] for x in met.get((s, r, a), [])} != set(cfg["eps"])
                       and pat != "short")
                   or {x[6] for x in met.get((s, r, a), [])} != thetas
                   or ({x[7] for x in met.get((s, r, a), [])} != set(cfg["axes"])
                       and pat != "short")]
        name = f"coverage ({pat!r} pairs, {len(pairs)}): every pair meets every eps, both axes"
        if pat == "short":
            group_eps = {x[5] for c in pairs for x in met.get(c, [])}
            missing += [f"eps {e:g}" for e in cfg["eps"] if e not in group_eps]
            out.append(V.check(f"coverage ({pat!r} pairs, {len(pairs)}): together every eps, "
                               f"each theta {sorted(thetas)}", not missing, len(missing),
                               "0 missing" + (f": {missing}" if missing else "")))
            n_eps = min(len({x[5] for x in met.get(c, [])}) for c in pairs)
            out.append(V.check(f"coverage ({pat!r} pairs): fewest eps met by one pair", False,
                               n_eps, f"every eps ({len(cfg['eps'])})", KNOWN_COST,
                               ceiling=len(cfg["eps"])))
            top = max((x[6] for c in pairs for x in met.get(c, [])), default=math.inf)
            out.append(V.check(f"coverage ({pat!r} pairs): largest theta met", False, top,
                               f"every theta (up to {max(cfg['thetas']):g})", KNOWN_COST,
                               ceiling=SHORT_THETA_MAX))
        else:
            out.append(V.check(name + " and every theta", not missing, len(missing),
                               "0 pairs missing a cell" + (f": {missing}" if missing else "")))
    return out


def _kvaerno5_tight(r):
    return r[1] == "kvaerno5" and r[2] <= 1e-8


def _group(recs, key):
    out = {}
    for r in recs:
        out.setdefault(key(r), []).append(r)
    return out


def _row(rs):
    ok = np.array([r[8] for r in rs])
    q = np.array([r[9] for r in rs])
    worst = float(np.max(q[ok])) if ok.any() else 0.0
    return len(rs), int((~ok).sum()), int((ok & ~(q <= 1.0)).sum()), worst


def run(mode: str, out: Path) -> dict:  # noqa: C901, PLR0915
    cfg = _config(mode)
    t0 = time.perf_counter()
    cache = Path(out) / "cache" / NAME if mode == "full" else None
    n_cached = sum(_cache_file(cache, t, cfg["n_cat"]).exists() for t in tasks(cfg)) \
        if cache is not None else 0
    recs = sweep(cfg, cache=cache)
    t_sweep = time.perf_counter() - t0
    prows = protocol_runs(cfg)
    wall = time.perf_counter() - t0
    checks, reg = [], {}
    dx = [r for r in recs if r[0] == "diffrax"]
    sc = [r for r in recs if r[0] == "scipy"]
    for cat in hard_places.CATEGORIES:
        for label, rs in (("", dx), (" of the scipy baseline", sc)):
            rc = [r for r in rs if r[4] == cat]
            if not rc:
                continue
            n, nf, ns, worst = _row(rc)
            checks.append(V.check(f"{cat}: silent results{label} ({n} rotations)", ns == 0, ns,
                                  "0 with success and error > the stated bound"))
            if not label:
                reg[f"{cat}|worst_ratio"] = V.regression(worst, "upper", 10.0, 1e-12)
            if cat in hard_places.WELL_POSED:
                tight = [r for r in rc if r[2] <= 1e-8 and not _kvaerno5_tight(r)]
                nft = _row(tight)[1] if tight else 0
                checks.append(V.check(
                    f"{cat}: failures{label} at rtol <= 1e-8 ({len(tight)} rotations"
                    + ("" if label else ", Kvaerno5 apart") + ")",
                    nft == 0, nft, "0 (the forward solution is unique and the field "
                    "Lipschitz along it)"))
            elif not label:
                rate = nf / max(n, 1)
                checks.append(V.check(f"{cat}: failure rate ({nf} of {n}, all flagged)",
                                      nf == 0, rate, "0", KNOWN_DEGENERATE,
                                      ceiling=CEILINGS[cat]))
                reg[f"{cat}|failure_rate"] = V.regression(rate, "abs", 0.2)
    kv = [r for r in dx if _kvaerno5_tight(r) and r[4] in hard_places.WELL_POSED]
    if kv:
        nf = _row(kv)[1]
        checks.append(V.check(
            f"Kvaerno5 at rtol <= 1e-8, well-posed categories: failure rate ({nf} of "
            f"{len(kv)}, all flagged)", nf == 0, nf / len(kv), "0", KNOWN_KVAERNO5,
            ceiling=KVAERNO5_TIGHT_CEILING))
        reg["kvaerno5 tight|failure_rate"] = V.regression(nf / len(kv), "abs", 0.2)
    for pr in prows:
        checks.append(V.check(
            f"protocol {pr['protocol']}, {pr['solver']} rtol {pr['rtol']:g}: silent results "
            f"per rotation ({pr['n']} rotations, {cfg['periods']} periods)",
            pr["silent"] == 0, pr["silent"], "0"))
        checks.append(V.check(
            f"protocol {pr['protocol']}, {pr['solver']} rtol {pr['rtol']:g}: failures on "
            "random points", pr["failures"] == 0, pr["failures"], "0 (rtol <= 1e-8)"))
        checks.append(V.check(
            f"protocol {pr['protocol']}, {pr['solver']}: period_map = its rotations chained",
            pr["chained"], pr["chained"], "bitwise equal"))
    if cfg["design"] == "cover":
        checks += _coverage_checks(dx, cfg)
    ok = np.array([r[8] for r in dx])
    q = np.array([r[9] for r in dx])
    const = np.percentile(BOUND_FACTOR * q[ok], PERCENTILES)
    # the constant per solver (every category, tolerance, eps and theta)
    solver_const = {}
    for solver, rs in sorted(_group(dx, lambda r: r[1]).items()):
        qs = np.array([r[9] for r in rs if r[8]])
        solver_const[solver] = dict(
            rotations=len(rs), successes=len(qs),
            **{f"p{k:g}": float(v) for k, v in zip(
                PERCENTILES, np.percentile(BOUND_FACTOR * qs, PERCENTILES), strict=True)})
    for k, v in zip(PERCENTILES, const, strict=True):
        if k in (99, 99.9):
            reg[f"C|p{k:g}"] = V.regression(float(v), "upper", 3.0, 1e-3)
    # tables: by category, eps and theta; by solver and tolerance
    by_cell = _group(dx, lambda r: (r[4], r[5], r[6]))
    cell_rows = [(c, e, f"{t:g}") + _row(rs)[:3] + (f"{_row(rs)[3]:.3g}",)
                 for (c, e, t), rs in sorted(by_cell.items(),
                                             key=lambda kv: (hard_places.CATEGORIES.index(
                                                 kv[0][0]), kv[0][1], kv[0][2]))]
    by_combo = _group(dx, lambda r: (r[1], r[2], r[3]))
    combo_rows = [(s, f"{rt:.0e}", f"{at:.0e}") + _row(rs)[:3] + (f"{_row(rs)[3]:.3g}",)
                  for (s, rt, at), rs in sorted(by_combo.items())]
    by_sc = _group(sc, lambda r: (r[1], r[4]))
    sc_rows = [(m, c) + _row(rs)[:3] + (f"{_row(rs)[3]:.3g}",)
               for (m, c), rs in sorted(by_sc.items())]
    by_eps = _group(dx, lambda r: r[5])
    eps_rows = [(e,) + _row(rs)[:3] + (f"{_row(rs)[3]:.3g}",) for e, rs in sorted(by_eps.items())]
    by_theta = _group(dx, lambda r: r[6])
    theta_rows = [(f"{t:g}",) + _row(rs)[:3] + (f"{_row(rs)[3]:.3g}",)
                  for t, rs in sorted(by_theta.items())]
    const_rows = [(k, v["successes"]) + tuple(f"{v[f'p{p:g}']:.3g}" for p in PERCENTILES)
                  for k, v in solver_const.items()]
    p_rows = [(pr["protocol"], pr["solver"], f"{pr['rtol']:.0e}", f"{pr['atol']:.0e}",
               pr["n"], pr["failures"], pr["silent"], f"{pr['worst']:.3g}",
               "yes" if pr["chained"] else "NO") for pr in prows]
    head = ["rotations", "failures", "silent", "worst error / bound"]
    md = [
        f"What: {len(dx)} diffrax rotations in {len(tasks(cfg))} batches of "
        f"{len(hard_places.CATEGORIES) * cfg['n_cat']} points ({cfg['n_cat']} per category), "
        f"eps {list(cfg['eps'])}, theta {list(cfg['thetas'])} rad, axes {list(cfg['axes'])}, "
        f"{len(cfg['combos'])} (solver, rtol, atol) pairs of "
        f"{sorted({c[0] for c in cfg['combos']})}"
        + (" in a covering design (every pair meets every eps once, and every theta and "
           "both axes; cost ceilings as stated below)" if cfg["design"] == "cover" else
           " cycling over the cells eps x theta x axis")
        + f", and {len(sc)} of the scipy baseline ({', '.join(cfg['scipy'])}), each against "
        f"the exact map; sweep {t_sweep:.0f} s"
        + (f" ({n_cached} of the {len(tasks(cfg))} batches from the cache of an earlier "
           "run of the same code)" if n_cached else "") + f", whole section {wall:.0f} s"
        + (f" ({cfg['workers']} processes)" if cfg["workers"] > 1 else "") + ". 'silent' = "
        "success with error > the stated bound 30 sqrt(max(rtol, atol)) (1 + theta/pi) / "
        "sqrt(1 - eps^2); 'worst' = the largest error of a successful result over that bound "
        "(above 1 only where a result is silent). Failures are flagged results (NaN, with a "
        "result code and message).",
        "",
        "By eps (all categories, solvers, tolerances, theta, axes):",
        "",
        V.md_table(["eps"] + head, eps_rows),
        "",
        "By theta:",
        "",
        V.md_table(["theta"] + head, theta_rows),
        "",
        "By category, eps and theta (all solvers, tolerances and axes together):",
        "",
        V.md_table(["category", "eps", "theta"] + head, cell_rows),
        "",
        "By solver and tolerance (all categories, eps, theta, axes):",
        "",
        V.md_table(["solver", "rtol", "atol"] + head, combo_rows),
        "",
        "The scipy baseline (a subsample):",
        "",
        V.md_table(["method", "category"] + head, sc_rows),
        "",
        f"Protocols, per rotation over {cfg['periods']} periods (the integrator and the exact "
        "map fed the same point each rotation; random points):",
        "",
        V.md_table(["protocol", "solver", "rtol", "atol"] + head + ["period_map chained"],
                   p_rows),
        "",
        f"Error constant C of 'error <= C sqrt(tol) (1 + theta/pi) / sqrt(1 - eps^2)' over "
        f"{int(ok.sum())} successful rotations (every category): "
        + ", ".join(f"p{k:g} {v:.3g}" for k, v in zip(PERCENTILES, const, strict=True))
        + f" (the stated C is {BOUND_FACTOR:g}). Per solver:",
        "",
        V.md_table(["solver", "successes"] + [f"p{k:g}" for k in PERCENTILES], const_rows),
        "",
        "Cost ceiling of the sweep (a known limitation): " + KNOWN_COST + ".",
        "",
        "Failure-rate ceilings at the degenerate places (known limitations): "
        + ", ".join(f"{k} {v:g}" for k, v in CEILINGS.items()) + ". " + KNOWN_DEGENERATE + ".",
    ]
    numbers = dict(
        wall_s=wall, sweep_s=t_sweep, cached_batches=n_cached,
        config={k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.items()},
        cells=[dict(category=c, eps=e, theta=t, rotations=a, failures=b, silent=d, worst=w)
               for (c, e, t), rs in by_cell.items()
               for a, b, d, w in [_row(rs)]],
        combos=[dict(solver=s, rtol=rt, atol=at, rotations=a, failures=b, silent=d, worst=w)
                for (s, rt, at), rs in by_combo.items() for a, b, d, w in [_row(rs)]],
        protocols=prows,
        constant={f"p{k:g}": float(v) for k, v in zip(PERCENTILES, const, strict=True)},
        constant_per_solver=solver_const,
        tasks=[list(t) for t in tasks(cfg)],
    )
    return V.section(NAME, TITLE, mode, md, figures=[], checks=checks, regression=reg,
                     numbers=numbers)


def main(argv=None) -> int:
    """`python validation/val_never_silent.py [--quick | --full] [--out DIR]`: this section."""
    return V.script_main(NAME, argv)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:
        sys.exit(_worker(sys.argv[2:]))
    sys.exit(main())
