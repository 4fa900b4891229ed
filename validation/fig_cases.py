"""The eight example cases of the seed paper (Figs. 2, 4, 5, 6): panels and a table.

For each case of `docs/MODEL.md` (theta_z, theta_x, Rbar at eps 0.15 and 0.05) this
computes, with the exact map and MODEL.md's conventions (N = 14, M = 10, 19,600 tracers,
p = 200 periods as in the study):

- `I(0..200)` and the tau-bias fit (tau, bias, R^2, RMSE, status), the fraction of tracers
  left out (in the flowing layer) at the samples, and for comparison the fit over the first
  100 periods (the paper's figures show 100 iterations);
- a panel per case (mixing pattern after 100 periods with 313,600 tracers, Poincare
  section of 16 seeds over 1,000 periods, I(n) with its fit) in `validation/figures/`;
- `validation/results/cases.json` and the Markdown table `validation/results/cases.md`,
  with the paper's stated behaviour beside our numbers and a plain verdict per case.

The verdict criteria are fixed here, before looking at the numbers, from the paper's
words: "mixes quickly/completely, bias almost 0" -> bias < 0.05; "mixes slowly but
eventually homogenises most of the mixture" -> bias < 0.05 and tau > 10; "KAM islands,
bias significant" -> bias > 0.1; "mixes to some extent but not completely, bias 0.15"
-> |bias - 0.15| < 0.05. Nothing in the conventions is tuned to match.

Usage: `python validation/fig_cases.py [--quick | --full] [--out DIR] [--figures DIR]
[--no-figures] [--figures-only]` (`--out`: the JSON and table, default `validation/results/`;
`--figures`: the panels, default `validation/figures/`; `--quick`: 40 periods, M = 6, small
pictures; for trying the script, not for the committed results. `--figures-only`: redraw
the panels from the committed `cases.json`, whose I(n) are those of the table; the patterns
and Poincare sections are recomputed, the results files are not touched). In code:
`run(mode, out, figures=..., draw=...)`.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import harness as V
import jax
import numpy as np

import tumbler_ode
from tumbler_ode import plotting
from tumbler_ode.analysis import mixing
from tumbler_ode.core.protocol import Protocol

#: (figure, theta_z deg, theta_x deg, Rbar, eps, the paper's words, criterion, test)
CASES = [
    ("Fig. 2(a)", 30, 5, 0.9, 0.15,
     "mixes to some extent but not completely after 100 iterations, relatively large bias "
     "of 0.15; 'lots of cutting but no shuffling'; Poincare section shows a great deal of "
     "regularity",
     "|bias - 0.15| < 0.05", lambda f: abs(f["bias"] - 0.15) < 0.05),
    ("Fig. 2(b)", 45, 65, 0.5, 0.15,
     "mixes quickly and completely: smaller tau than Fig. 2(a) and a bias of almost 0; "
     "Poincare section shows no regularity",
     "bias < 0.05", lambda f: f["bias"] < 0.05),
    ("Fig. 4(a)", 180, 180, 0.62, 0.15,
     "period-one KAM islands: bias significant, tau not very large (a chaotic sea between "
     "the islands is quickly homogenised)",
     "bias > 0.1", lambda f: f["bias"] > 0.1),
    ("Fig. 4(b)", 355, 180, 0.88, 0.15,
     "mixes very slowly but eventually homogenises most of the mixture; no KAM islands "
     "('suboptimal' re-orientation, theta_z near 360 deg)",
     "bias < 0.05 and tau > 10", lambda f: f["bias"] < 0.05 and f["tau"] > 10),
    ("Fig. 5(a)", 30, 180, 0.71, 0.05,
     "thin-layer example of 'lots of cutting but no shuffling' (small theta_z): incomplete "
     "mixing, regular Poincare section",
     "bias > 0.1", lambda f: f["bias"] > 0.1),
    ("Fig. 5(b)", 305, 55, 0.23, 0.05,
     "fully chaotic: mixes, no KAM islands or other barriers; Poincare section without "
     "regularity",
     "bias < 0.05", lambda f: f["bias"] < 0.05),
    ("Fig. 6(a)", 85, 85, 0.4, 0.05,
     "period-two KAM islands: bias significant, tau not very large",
     "bias > 0.1", lambda f: f["bias"] > 0.1),
    ("Fig. 6(b)", 355, 205, 0.88, 0.05,
     "mixes very slowly but eventually homogenises most of the mixture; no KAM islands",
     "bias < 0.05 and tau > 10", lambda f: f["bias"] < 0.05 and f["tau"] > 10),
]


#: Visual reading of the committed panels (by the author of this script, 2026-12-13, from
#: `validation/figures/case_*.png`). Not computed: it is printed beside the numbers so that
#: qualitative disagreements with the paper are stated too.
VISUAL_NOTES = {
    "Fig. 2(a)": "Poincare section regular (wavy invariant curves across the shell), as the "
                 "paper says; pattern of thin filaments with large empty regions (material "
                 "from the initially empty layer cap); but the bias is ~4x the paper's 0.15 "
                 "(0.57 over 200 periods, 0.72 over 100).",
    "Fig. 2(b)": "No regularity visible; I(n) reaches the 1/M^2 floor: agrees.",
    "Fig. 4(a)": "Two elliptic islands in pattern (one gray, one black) and Poincare section; "
                 "chaotic sea around them: agrees.",
    "Fig. 4(b)": "No islands visible; slow, complete decay: agrees.",
    "Fig. 5(a)": "Pattern keeps large gray and black regions, but the Poincare section (16 "
                 "seeds x 1000 periods) shows no regular curves, unlike the paper's "
                 "'regular' Poincare section; I(n) alternates from period to period "
                 "(theta_x = 180 deg).",
    "Fig. 5(b)": "No regularity visible; fast, complete mixing: agrees.",
    "Fig. 6(a)": "Pairs of small islands and two large unvisited regions in the Poincare "
                 "section (consistent with period-two islands); I(n) still decreasing at "
                 "n = 200, so tau and bias depend on the window (R^2 0.92).",
    "Fig. 6(b)": "No islands visible; slow, complete decay: agrees.",
}


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=V.VALIDATION_DIR,
                              text=True, capture_output=True, check=True).stdout.strip()
    except Exception:  # pragma: no cover
        return "unknown"


def _fit_dict(fit):
    return {k: (float(v) if isinstance(v, float | np.floating) else str(v))
            for k, v in fit._asdict().items()}


def compute(periods=200, N=14, M=10):
    """Intensity curves of the eight cases (one batched, compiled call) and their fits."""
    tz = np.deg2rad([c[1] for c in CASES])
    tx = np.deg2rad([c[2] for c in CASES])
    rb = np.array([c[3] for c in CASES], dtype=np.float64)
    ep = np.array([c[4] for c in CASES], dtype=np.float64)
    t0 = time.perf_counter()
    I, left = mixing.intensity_curve_batch(rb, Protocol(ep, ep, tz, tx), periods=periods, N=N, M=M)
    I, left = np.asarray(I), np.asarray(left)
    wall = time.perf_counter() - t0
    fits = mixing.fit_tau_bias(I)
    fits100 = mixing.fit_tau_bias(I, periods=min(100, periods))
    return I, left, fits, fits100, wall


def run(mode: str, out: Path, *, figures: Path | None = None, draw: bool = True) -> dict:
    """Compute the eight cases, write `out/cases.json` and `out/cases.md` (`cases_quick.*`
    in quick mode: 40 periods, M = 6, small pictures) and, with `draw`, the panels into
    `figures` (default: `out`). **Returns:** `{"meta": ..., "cases": [...]}`."""
    V.check_mode(mode)
    quick = mode == "quick"
    out = Path(out)
    figures = Path(figures) if figures is not None else out
    periods, M = (40, 6) if quick else (200, 10)
    N = 14
    pattern_M, poincare_periods = (12, 200) if quick else (40, 1000)
    suffix = "_quick" if quick else ""

    I, left, fits, fits100, wall = compute(periods, N, M)
    T = N * N * M * M
    rows = []
    for i, (figref, a_z, a_x, rbar, eps, words, crit, test) in enumerate(CASES):
        f = {k: (v[i].item() if hasattr(v[i], "item") else v[i])
             for k, v in fits._asdict().items()}
        f100 = {k: (v[i].item() if hasattr(v[i], "item") else v[i])
                for k, v in fits100._asdict().items()}
        agrees = bool(test(f))
        rows.append(dict(
            figure=figref, theta_z_deg=a_z, theta_x_deg=a_x, rbar=rbar, eps=eps,
            N=N, M=M, periods=periods,
            tau=f["tau"], bias=f["bias"], r2=f["r2"], rmse=f["rmse"], status=f["status"],
            fit_message=f["message"],
            fit_100=dict(tau=f100["tau"], bias=f100["bias"], r2=f100["r2"],
                         rmse=f100["rmse"], status=f100["status"]),
            left_out_fraction_mean=float(left[i, 1:].mean() / T),
            left_out_fraction_final=float(left[i, -1] / T),
            I=[float(v) for v in I[i]], left_out=[int(v) for v in left[i]],
            paper_statement=words, criterion=crit, agrees_with_paper=agrees,
        ))

    if draw:
        for i, r in enumerate(rows):
            _panel(i, r, I[i], left[i], N, M, pattern_M, poincare_periods, suffix, figures)

    meta = dict(
        description="Eight example cases of the seed paper (Figs. 2, 4, 5, 6), exact map, "
                    "MODEL.md conventions",
        method="exact", N=N, M=M, periods=periods, n_tracers=T,
        batch_wall_s=wall, git_commit=_git_commit(),
        tumbler_ode=tumbler_ode.__version__, jax=jax.__version__,
        backend=jax.default_backend(), machine=platform.machine(),
        date=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        rmse_definition="sqrt(SSE / (n_samples - 2)) over n = 0..p",
        verdict_rule="criterion fixed from the paper's words before computing; see "
                     "validation/fig_cases.py",
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / f"cases{suffix}.json").write_text(
        json.dumps(dict(meta=meta, cases=rows), indent=1) + "\n")
    md = _markdown(rows, meta)
    (out / f"cases{suffix}.md").write_text(md)
    print(md)
    return dict(meta=meta, cases=rows)


def redraw(out: Path, figures: Path) -> None:
    """Redraw the panels into `figures` from `out/cases.json` (results untouched)."""
    data = json.loads((Path(out) / "cases.json").read_text())
    meta = data["meta"]
    for i, r in enumerate(data["cases"]):
        I, left = np.asarray(r["I"]), np.asarray(r["left_out"])
        _panel(i, r, I, left, meta["N"], meta["M"], 40, 1000, "", Path(figures))


def rewrite_table(out: Path) -> str:
    """Rewrite `out/cases.md` from `out/cases.json` (no computation); returns the table."""
    data = json.loads((Path(out) / "cases.json").read_text())
    md = _markdown(data["cases"], data["meta"])
    (Path(out) / "cases.md").write_text(md)
    return md


def main(argv=None) -> int:
    """`python validation/fig_cases.py [--quick | --full] [--out DIR] [--figures DIR] ...`"""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 argument_default=argparse.SUPPRESS)
    ap.add_argument("--figures", type=Path,
                    help=f"folder of the panels (default: {V.committed('figures')})")
    ap.add_argument("--no-figures", action="store_true", help="numbers only")
    ap.add_argument("--table-only", action="store_true",
                    help="rewrite cases.md from the existing cases.json (no computation)")
    ap.add_argument("--figures-only", action="store_true",
                    help="redraw the panels from the existing cases.json (results untouched)")
    mode, out, opts = V.script_args(ap, argv)
    figures = opts.get("figures", V.committed("figures"))
    if opts.get("figures_only"):
        redraw(out, figures)
    elif opts.get("table_only"):
        print(rewrite_table(out))
    else:
        run(mode, out, figures=figures, draw=not opts.get("no_figures"))
    return 0


def _panel(i, r, I, left, N, M, pattern_M, poincare_periods, suffix, figures):
    """Draw and save the panel of case `i` (row `r`) from its I(n) and left-out counts."""
    T = N * N * M * M
    proto = Protocol.from_degrees(r["eps"], r["eps"], r["theta_z_deg"], r["theta_x_deg"])
    curve = mixing.IntensityCurve(np.asarray(I), np.asarray(left), T, r["rbar"], proto, N, M,
                                  "exact")
    panel = plotting.case_panel(r["rbar"], proto,
        curve=curve, pattern_M=pattern_M, poincare_periods=poincare_periods,
        title=f"{r['figure']} of the paper (case {i + 1})")
    stem = (f"case_{i + 1}_tz{r['theta_z_deg']}_tx{r['theta_x_deg']}"
            f"_R{r['rbar']}_eps{r['eps']}{suffix}")
    paths = plotting.save_figure(panel.figure, figures / stem)
    r["figures"] = [_shown(p) for p in paths]
    print(f"wrote {', '.join(r['figures'])}", flush=True)


def _shown(path: Path) -> str:
    """`path` relative to the repository when inside it (as committed), else absolute."""
    try:
        return str(Path(path).resolve().relative_to(V.VALIDATION_DIR.parent))
    except ValueError:
        return str(path)


def _markdown(rows, meta):
    out = [
        f"# The eight example cases (exact map, N = {meta['N']}, M = {meta['M']}, "
        f"p = {meta['periods']} periods)",
        "",
        "Fit `I(n) ~ (I(0) - bias) exp(-n/tau) + bias` over n = 0..p; RMSE = "
        "sqrt(SSE/(n - 2)); 'left out' = mean fraction of tracers in the flowing layer at "
        "the samples n >= 1. 'fit 100' = the same fit over n = 0..100 (the paper's figures "
        "show 100 iterations). Verdict criteria are fixed from the paper's words (see "
        "`validation/fig_cases.py`). Rounding as in `docs/PAPER.md`: tau to 0.1 period, "
        "bias to 0.001.",
        "",
        "| case | theta_z, theta_x (deg) | Rbar | eps | tau | bias | [R^2, RMSE] | status "
        "| left out | fit 100: tau, bias | paper says | criterion | agrees |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        f1 = r["fit_100"]
        out.append(
            f"| {r['figure']} | {r['theta_z_deg']}, {r['theta_x_deg']} | {r['rbar']} | "
            f"{r['eps']} | {r['tau']:.1f} | {r['bias']:.3f} | [{r['r2']:.4f}, "
            f"{r['rmse']:.4f}] | {r['status']} | {100 * r['left_out_fraction_mean']:.1f}% | "
            f"{f1['tau']:.1f}, {f1['bias']:.3f} | {r['paper_statement']} | {r['criterion']} "
            f"| {'yes' if r['agrees_with_paper'] else '**NO**'} |"
        )
    out += ["", "Visual reading of the panels (`validation/figures/case_*`; not computed):", ""]
    out += [f"- {r['figure']}: {VISUAL_NOTES[r['figure']]}" for r in rows
            if r["figure"] in VISUAL_NOTES]
    bad = [r for r in rows if not r["agrees_with_paper"]]
    out.append("")
    if bad:
        out.append("Disagreements with the paper's statements (by the criteria above):")
        for r in bad:
            out.append(f"- {r['figure']} ({r['theta_z_deg']}, {r['theta_x_deg']}, "
                       f"Rbar {r['rbar']}, eps {r['eps']}): we find tau = {r['tau']:.1f}, "
                       f"bias = {r['bias']:.3f}; the paper says: {r['paper_statement']}.")
    else:
        out.append("All eight cases agree with the paper's stated behaviour.")
    out.append("")
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
