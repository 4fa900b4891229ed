"""The validation harness: run every validation script, collect the numbers, write one report.

This file lives in the repository's `validation/` folder, next to the scripts it runs; it is
not part of the installed package. `tumbler-ode validate [--suite DIR]` loads `DIR/harness.py`
(default `./validation`), and the scripts import it as `import harness as V` (their folder is
on `sys.path` when they run as scripts; the harness puts it there when it loads them).

`run_validation(mode, out_dir)` (CLI: `tumbler-ode validate [--quick | --full] [--out DIR]`)
runs the scripts `val_*.py` in this process (so compiled functions are shared between them),
each through its `run(mode, out_dir) -> dict`, then the benchmark and figure scripts of the
other subsystems (`bench_*.py`, `fig_*.py`; full mode runs those that write only to their
`--out`, quick mode reads the committed JSON in `committed("results")`), and writes to
`out_dir`:

- `report.md`: one section per script (what was measured, tables, figures, checks);
- `results.json`: every number, every check;
- the PNG figures;
- `regression/<name>.json`: the numbers behind each figure with their regression
  tolerances (`committed("regression")` holds the committed quick-mode copies that
  `tests/test_validation.py` compares with).

**The script contract.** Every `bench_*.py`, `fig_*.py` and `val_*.py` exposes
`run(mode: str, out: Path) -> dict` (`mode` is `"quick"` or `"full"`); it writes its files
under `out` only, and `main(argv)` is a thin command line over it whose default `--out` is
the committed location, `committed(kind)`. Angles are converted with `np.deg2rad` or
`Protocol.from_degrees`; no script keeps its own path or degree constants.

A validation script's result is a dict with `name`, `title`, `mode`, `markdown` (the
section text, tables included), `figures` (file names in `out_dir`), `checks` (list of
`Check` dicts: `name`, `passed`, `value`, `criterion`), `numbers` (anything JSON-able) and
`regression` (a dict of `Regression` entries). A failed check names its case.

The fixed points of the model's singular and degenerate places used by the hard-case
validation live with the sampled ones in `tumbler_ode.core.hard_places` (`fixed`).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import platform
import subprocess
import sys
import time
import traceback
from pathlib import Path

import numpy as np

__all__ = [
    "EXTERNAL",
    "MODES",
    "SCRIPTS",
    "VALIDATION_DIR",
    "TALK_RC",
    "check",
    "check_mode",
    "output_dirs",
    "settings_main",
    "settings_parser",
    "parser",
    "run_main",
    "machine_info",
    "write_bench",
    "figure_args",
    "committed",
    "save_png",
    "script_args",
    "settings",
    "talk_style",
    "failed",
    "regression",
    "compare_regression",
    "md_table",
    "close_progress",
    "steps",
    "sweep",
    "load_script",
    "run_script",
    "run_validation",
    "script_main",
]

MODES = ("quick", "full")

#: The suite's folder: this file's (scripts, committed results, report and regression data).
VALIDATION_DIR = Path(__file__).resolve().parent

#: Where the committed outputs of each kind live (`committed(kind)`), relative to
#: `VALIDATION_DIR`.
_COMMITTED = {
    "results": "results",          # bench_*.json, cases.json/md, fig_* numbers
    "figures": "figures",          # the figure scripts' PNG/PDF
    "report": "report",            # the committed full-mode report
    "regression": "regression",    # the committed quick-mode regression numbers
    "study": "study",              # the study benchmark and figures
    "docs-figures": "../docs/figures",  # figures of docs/MODEL.md
}


def committed(kind: str) -> Path:
    """The committed location of outputs of `kind` (one of `"results"`, `"figures"`,
    `"report"`, `"regression"`, `"study"`, `"docs-figures"`): the default `--out` of the
    scripts' command lines. `run(mode, out)` itself writes only under its `out`."""
    if kind not in _COMMITTED:
        raise ValueError(f"unknown output kind {kind!r}: expected one of {tuple(_COMMITTED)}")
    return (VALIDATION_DIR / _COMMITTED[kind]).resolve()


def _on_path() -> None:
    """Make `import harness` give this module (scripts loaded by `load_script` import it)."""
    d = str(VALIDATION_DIR)
    if d not in sys.path:
        sys.path.insert(0, d)
    sys.modules.setdefault("harness", sys.modules[__name__])

#: The validation scripts of this suite, in report order.
SCRIPTS = (
    "val_never_silent",
    "val_work_precision",
    "val_convergence",
    "val_hard_cases",
    "val_chaos",
    "val_dynamics_orbits",
    "val_diffusion",
    "val_segregation",
    "val_pwi",
    "val_paper",
)

#: Scripts of other subsystems: (file, arguments in full mode, or `None`: not run by the
#: suite, because the script takes long, needs an accelerator or starts a cluster; its
#: committed JSON is read instead). A script that is run gets `--out {out}/external`, so
#: its JSON lands in the report folder. Quick mode reads the committed JSON of all of them.
EXTERNAL = (
    ("bench_exact.py", ["--full", "--points", "49000", "--periods", "10", "--repeats", "3",
                        "--out", "{out}/external"]),
    ("bench_integrate.py", None),
    ("fig_cases.py", None),
    ("bench_study.py", None),
    ("bench_workers.py", None),
    ("fig_dynamics.py", None),
    ("fig_volume.py", None),
    ("fig_peclet_band.py", None),
    ("bench_diffusion.py", None),
    ("bench_diffusion_weak.py", None),
    ("bench_diffusion_order.py", None),
    ("bench_segregation.py", None),
    ("fig_segregation_islands.py", None),
    ("bench_gpu.py", None),
    ("bench_closure.py", None),
    ("bench_pwi.py", None),
)


# --------------------------------------------------------------------------------------
# Building blocks for the scripts
# --------------------------------------------------------------------------------------


def jsonable(v):
    """A JSON-able version of `v` (NumPy scalars and arrays to Python; NaN/inf as str)."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else str(f)
    return v


def check(name: str, passed, value, criterion: str, known: str | None = None,
          ceiling: float | None = None) -> dict:
    """One pass/fail check: `name` names the case, `criterion` states the pass condition.

    `known`: for a failure that is a documented limitation of the code under test (not of
    the suite), the mathematical argument for it. A known limitation is not a pass: it
    needs a committed `ceiling` on `value` (the measured value times a stated factor), and
    it is reported as **KNOWN** (listed in the report's "Known limitations", not failing
    the run) only while `value <= ceiling`. Above the ceiling, or without one, it is a
    failure. A passing check ignores both. A silently wrong answer is never known: pass
    `known=None` for those checks.
    """
    passed = bool(passed)
    is_known = False
    if not passed and known is not None:
        v = float(value) if value is not None else math.nan
        is_known = ceiling is not None and math.isfinite(v) and v <= float(ceiling)
        if not is_known:
            why = "no ceiling" if ceiling is None else f"{v:.3g} above its ceiling {ceiling:g}"
            criterion = f"{criterion} (known limitation, but {why})"
    return dict(name=str(name), passed=passed, value=jsonable(value), criterion=str(criterion),
                known=str(known) if is_known else None,
                ceiling=None if ceiling is None else float(ceiling))


def failed(c: dict) -> bool:
    """A check that failed and is not a known limitation."""
    return not c["passed"] and not c.get("known")


def regression(value, kind: str, tol: float = 0.0, floor: float = 0.0) -> dict:
    """A regression entry: how a later run's `value` must relate to this one.

    - `"upper"`: new `<= tol * value + floor` (errors: an upper bound, `tol` a factor);
    - `"rel"`: `|new - value| <= tol * |value| + floor`;
    - `"abs"`: `|new - value| <= tol`;
    - `"equal"`: equal (integers, flags, strings).

    Timings are never regression entries.
    """
    if kind not in ("upper", "rel", "abs", "equal"):
        raise ValueError(f"unknown regression kind {kind!r}")
    return dict(value=jsonable(value), kind=kind, tol=float(tol), floor=float(floor))


def compare_regression(new: dict, ref: dict) -> list[str]:
    """Compare the regression numbers of a new run (`{key: entry}`) with committed ones.

    **Returns:** one line per violation (`"key: new ... vs committed ... (criterion)"`);
    empty when every committed entry is matched. Keys missing from `new` are violations.
    """
    bad = []
    for key, r in ref.items():
        if key not in new:
            bad.append(f"{key}: missing from the new run")
            continue
        a, b, tol, floor = new[key]["value"], r["value"], r["tol"], r["floor"]
        kind = r["kind"]
        if kind == "equal":
            ok = a == b
            crit = "equal"
        else:
            a, b = float(a), float(b)
            if kind == "upper":
                ok = a <= tol * b + floor
                crit = f"<= {tol:g} x committed + {floor:g}"
            elif kind == "rel":
                ok = abs(a - b) <= tol * abs(b) + floor
                crit = f"within {tol:g} relative + {floor:g}"
            else:
                ok = abs(a - b) <= tol
                crit = f"within {tol:g}"
            ok = ok or (math.isnan(a) and math.isnan(b))
        if not ok:
            bad.append(f"{key}: new {a!r} vs committed {b!r} ({crit})")
    return bad


#: Matplotlib settings of the report figures: readable on a slide (a 16:9 slide shows a
#: 16-inch-wide figure at about half size, so text is 13-16 pt).
TALK_RC = {"font.size": 14, "axes.titlesize": 15, "axes.labelsize": 15,
           "xtick.labelsize": 13, "ytick.labelsize": 13, "legend.fontsize": 12,
           "figure.titlesize": 17, "lines.linewidth": 2.0, "lines.markersize": 7,
           "axes.grid": True, "grid.alpha": 0.3, "figure.constrained_layout.use": True}

#: Resolution of the report's PNG figures.
DPI = 300


def talk_style():
    """A context (`with V.talk_style(): ...`) in which figures are made and saved with
    `TALK_RC` (the Agg backend: no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    return matplotlib.rc_context(TALK_RC)


def save_png(fig, out: Path | str, name: str) -> str:
    """Save `fig` as `out/name` (PNG, `DPI` dots per inch), close it; **returns** `name`."""
    import matplotlib.pyplot as plt

    fig.savefig(Path(out) / name, dpi=DPI)
    plt.close(fig)
    return name


#: Progress reporters of the script now running (`steps`, `sweep`): `run_script` closes
#: those a script left open (it raised in the middle of a sweep), so that no line about
#: a finished section keeps coming.
_OPEN_PROGRESS: list = []


def sweep(items, desc: str, unit: str = "case", total: int | None = None):
    """Iterate over `items` (a script's sweep loop: `for c in V.sweep(CASES, "val_x:
    cases"):`) and show how far it got: on a terminal a tqdm bar, in a log (a file, a pipe,
    CI, `tumbler-ode validate` in the background) a line every ~15 s
    (`$TUMBLER_ODE_PROGRESS_S`) with done/total, the measured rate and the time left
    (`tumbler_ode.progress`), and one at the end if the loop took longer than that:

        val_chaos: rtol 1e-06: 26/40 periods (65%), 1.08 periods/s, elapsed 24 s, ~13 s left

    `total` defaults to `len(items)` (a generator without `total`: counts, no time left).
    Work shorter than one interval prints nothing. The same call reports under
    `run_validation` (the harness's own line counts sections, this one the script's
    cases), as a standalone script and inside a test."""
    if total is None:
        try:
            total = len(items)
        except TypeError:
            total = 0
    p = steps(total, desc, unit)
    try:
        for item in items:
            yield item
            p.update(1)
    finally:
        p.close()
        if p in _OPEN_PROGRESS:
            _OPEN_PROGRESS.remove(p)


def steps(total: int, desc: str, unit: str = "step"):
    """A progress reporter for `total` steps of work that is not one loop (the phases of
    a script, the inner loop of a nested sweep): `with V.steps(4, "val_x", unit="part") as
    p: ...; p.update(1)`. Lines as in `sweep`."""
    # lazy: every script imports the harness; tqdm is imported only on a terminal
    from tumbler_ode import progress

    p = progress.bar(total, desc=desc, unit=unit)
    _OPEN_PROGRESS.append(p)
    return p


def close_progress() -> int:
    """Close the progress reporters the running script left open; **returns** how many."""
    n = 0
    while _OPEN_PROGRESS:
        _OPEN_PROGRESS.pop().close()
        n += 1
    return n


def md_table(header, rows) -> str:
    """A Markdown table from a header and rows (cells formatted with `str`)."""
    def cell(v):
        if isinstance(v, float):
            return f"{v:.3g}"
        return str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------
# Running scripts
# --------------------------------------------------------------------------------------


def check_names(only) -> list[str]:
    """The scripts named by `only` (names from `SCRIPTS`, with or without `val_`; `None`:
    all); raises `ValueError` naming the unknown ones."""
    if not only:
        return list(SCRIPTS)
    want = [n if n.startswith("val_") else f"val_{n}" for n in only]
    unknown = [n for n in want if n not in SCRIPTS]
    if unknown:
        raise ValueError(f"unknown validation script(s) {unknown}: expected {SCRIPTS}")
    return want


def check_mode(mode: str) -> str:
    """`mode` if it is one of `MODES`, else `ValueError`."""
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}: expected one of {MODES}")
    return mode


def load_script(name: str, directory: Path | str | None = None):
    """Import `<directory>/<name>.py` (default: this suite's folder) as a module (the folder
    is not a package; the script's `import harness` gives this module)."""
    _on_path()
    d = Path(directory) if directory is not None else VALIDATION_DIR
    path = d / f"{name}.py"
    if not path.exists():
        raise ValueError(f"validation script {path} not found")
    spec = importlib.util.spec_from_file_location(f"tumbler_validation_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run_script(name: str, mode: str, out_dir: Path | str) -> dict:
    """Run one validation script in this process; never raises for a failing script.

    **Returns:** its result dict, with `wall_s` added; a script that raised gets one failed
    check naming the exception.
    """
    check_mode(mode)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0, c0 = time.perf_counter(), _cpu_s()
    try:
        res = load_script(name).run(mode, out)
    except Exception as e:  # a crashing script is a failed validation, reported as such
        tb = traceback.format_exc()
        res = dict(name=name, title=name, mode=mode, figures=[], numbers={}, regression={},
                   markdown=f"**The script raised an exception:**\n\n```\n{tb[-3000:]}\n```\n",
                   checks=[check(f"{name} runs", False, repr(e), "no exception")])
    finally:
        close_progress()
    res["wall_s"] = time.perf_counter() - t0
    res["cpu_s"] = _cpu_s() - c0
    res = jsonable(res)
    (out / "regression").mkdir(exist_ok=True)
    (out / "regression" / f"{name}.json").write_text(
        json.dumps(dict(name=name, mode=mode, regression=res.get("regression", {})),
                   indent=1) + "\n")
    return res


def _cpu_s() -> float:
    """CPU seconds of this process (user + system, all threads): on a shared machine the
    wall time says little, the CPU time is what the run would cost on idle cores."""
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _load() -> str:
    try:
        return ", ".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:  # pragma: no cover
        return "n/a"


def _summarise_json(path: Path, limit: int = 24) -> list[tuple[str, str]]:
    """Up to `limit` scalar (key path, value) pairs of a JSON file, for the report."""
    try:
        data = json.loads(path.read_text())
    except Exception as e:
        return [("(unreadable)", repr(e))]
    rows: list[tuple[str, str]] = []

    def walk(v, key):
        if len(rows) >= limit:
            return
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, f"{key}.{k}" if key else str(k))
        elif isinstance(v, (int, float, bool)) or (isinstance(v, str) and len(v) < 80):
            rows.append((key, f"{v:.4g}" if isinstance(v, float) else str(v)))

    walk(data, "")
    return rows


def _external(mode: str, out: Path, timeout: float, log) -> dict:
    """Run (full) or read (quick) the other subsystems' benchmark and figure scripts."""
    rows, md, checks = [], [], []
    results_dir = committed("results")
    for fname, args in EXTERNAL:
        path = VALIDATION_DIR / fname
        if not path.exists():
            rows.append((fname, "not in the repository", "-", "-"))
            continue
        if mode == "full" and args is not None:
            (out / "external").mkdir(exist_ok=True)
            cmd = [sys.executable, str(path)] + [a.format(out=out.resolve()) for a in args]
            log(f"[validate] running {fname} ...")
            t0 = time.perf_counter()
            try:
                p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                                   cwd=VALIDATION_DIR.parent)
                rc, tail = p.returncode, (p.stdout + p.stderr)[-1500:]
            except subprocess.TimeoutExpired:
                rc, tail = "timeout", f"stopped after {timeout:.0f} s"
            wall = time.perf_counter() - t0
            (out / "external" / f"{fname}.log").write_text(str(tail))
            rows.append((fname, f"ran (rc {rc})", f"{wall:.0f} s", " ".join(cmd[2:]) or "defaults"))
            checks.append(check(f"{fname} runs", rc == 0, rc, "exit code 0"))
        else:
            rows.append((fname, "committed results read (regenerate: "
                         f"`python validation/{fname}`)", "-", "-"))
    md.append(md_table(["script", "status", "wall time", "arguments"], rows))
    jsons = sorted(results_dir.glob("*.json")) if results_dir.exists() else []
    jsons += sorted(committed("study").glob("*.json"))
    if mode == "full":
        jsons = sorted((out / "external").glob("*.json")) + jsons
    for j in jsons:
        md.append(f"\n**`{j.relative_to(out) if out in j.parents else j.name}`** "
                  f"(first scalar entries):\n")
        md.append(md_table(["key", "value"], _summarise_json(j)))
    return dict(name="external", title="Benchmarks and figures of the other subsystems",
                mode=mode, markdown="\n".join(md) + "\n", figures=[], checks=checks,
                numbers={}, regression={})


def _write_report(results: list[dict], mode: str, out: Path, meta: dict) -> Path:
    n_fail = sum(failed(c) for r in results for c in r["checks"])
    n_known = sum(bool(c.get("known")) for r in results for c in r["checks"])
    n_all = sum(len(r["checks"]) for r in results)
    lines = [
        "# tumbler_ode validation report",
        "",
        f"Mode **{mode}**, written {meta['date']} on {meta['machine']}; total wall time "
        f"{meta['wall_s']:.0f} s"
        + (f" (sum of the sections; {meta['reused_sections']} of them saved by an earlier "
           "run of the same mode and reused with `--resume`)" if meta.get("reused_sections")
           else "") + f". Checks: **{n_all - n_fail - n_known} of {n_all} passed**"
        + (f", {n_known} known limitations" if n_known else "")
        + (f", **{n_fail} FAILED**." if n_fail else "."),
        "",
        "Produced by `tumbler-ode validate --" + mode + "` (`validation/harness.py`); "
        "the scripts and their pass criteria are listed in `validation/README.md`. "
        "Numbers: `results.json`; regression data: `regression/`.",
        "",
        f"Machine load (1, 5, 15 min) at the start: {meta['load_start']}, at the end: "
        f"{meta['load_end']} (shared machine: wall times are inflated by other users' "
        f"processes; CPU time is the cost on idle cores). CPU time of the suite: "
        f"{meta['cpu_s']:.0f} s.",
        "",
        md_table(["section", "checks passed", "known limitations", "wall time", "CPU time"],
                 [(f"[{r['title']}](#{r['name']})", f"{sum(c['passed'] for c in r['checks'])}"
                   f"/{len(r['checks'])}", sum(bool(c.get("known")) for c in r["checks"]),
                   f"{r.get('wall_s', 0):.0f} s", f"{r.get('cpu_s', 0):.0f} s")
                  for r in results]),
        "",
    ]
    if n_fail:
        lines += ["## Failed checks", ""]
        lines += [f"- **{r['name']}**: {c['name']}: value {c['value']} (criterion: "
                  f"{c['criterion']})" for r in results for c in r["checks"] if failed(c)]
        lines.append("")
    if n_known:
        lines += ["## Known limitations (failed checks of the code under test, documented)", ""]
        texts: dict[str, list[str]] = {}
        for r in results:
            for c in r["checks"]:
                if c.get("known"):
                    texts.setdefault(c["known"], []).append(
                        f"  - **{r['name']}**: {c['name']}: value {c['value']} (criterion: "
                        f"{c['criterion']})")
        for text, items in texts.items():
            lines += [f"- {text}:"] + items
        lines.append("")
    for r in results:
        lines += [f'<a id="{r["name"]}"></a>', "", f"## {r['title']}", "", r["markdown"], ""]
        for f in r.get("figures", []):
            lines += [f"![{f}]({f})", ""]
        if r["checks"]:
            lines += ["Checks:", "", md_table(
                ["", "check", "value", "criterion"],
                [("PASS" if c["passed"] else ("KNOWN" if c.get("known") else "**FAIL**"),
                  c["name"],
                  c["value"] if not isinstance(c["value"], float) else f"{c['value']:.3g}",
                  c["criterion"]) for c in r["checks"]]), ""]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def run_validation(mode: str = "quick", out_dir: Path | str = "validation_report", *,
                   only: list[str] | None = None, external: bool = True,
                   external_timeout: float = 900.0, resume: bool = False,
                   log=print) -> dict:
    """Run the validation suite and write the report.

    **Arguments:**

    - `mode`: `"quick"` (CI: reduced point sets, tolerances and periods; a few minutes on
      two cores) or `"full"` (the report committed under `validation/report/`).
    - `out_dir`: the report folder (created).
    - `only`: run only these scripts (names from `SCRIPTS`, with or without `val_`).
    - `external`: include the other subsystems' scripts (full mode runs them, each with
      `external_timeout` seconds; quick mode reads their committed JSON).
    - `resume`: reuse the result of every script that an earlier run in the same mode
      saved under `out_dir/sections/` (scripts that crashed are run again).
    - `log`: a `print`-like function for progress lines.

    **Returns:** `{"report": path, "results": [...], "failed": [lines], "wall_s": s}`.

    **Raises:** `guard.Interrupted` (a `KeyboardInterrupt`) on SIGINT/SIGTERM (under
    `guard.interrupts`), saying how many sections were saved: every finished script's
    result is in `out_dir/sections/`, and `resume=True` reuses them.
    """
    from tumbler_ode import guard

    check_mode(mode)
    names = check_names(only)
    guard.check_output(out_dir, "dir", "--out")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0, c0, load_start = time.perf_counter(), _cpu_s(), _load()
    results = {}
    # cheap scripts first (a crash late in a long run loses less); report order: SCRIPTS
    order = sorted(names, key=lambda n: n == "val_work_precision")
    current = ["the start"]
    try:
        return _run_sections(mode, out, names, order, external and not only, external_timeout,
                             resume, log, t0, c0, load_start, results, current)
    except KeyboardInterrupt as e:
        saved = sorted(p.stem for p in (out / "sections").glob("*.json")) \
            if (out / "sections").is_dir() else []
        raise guard.Interrupted.wrap(
            e, f"during {current[0]}; {len(saved)} finished section(s) saved in "
               f"{out / 'sections'}; rerun with --resume to reuse them") from None


def _run_sections(mode, out, names, order, external, external_timeout, resume, log, t0, c0,
                  load_start, results, current):
    from tumbler_ode import guard
    from tumbler_ode import progress as progress_lines

    # in a log (not a terminal), a line every ~15 s: sections done, rate, time left (for
    # one section, its script's own lines say more: `sweep`, `steps`)
    bar = progress_lines.bar(len(order), desc="validate", unit="section",
                             enabled=not progress_lines.draws_bars() and len(order) > 1)
    try:
        for name in order:
            current[0] = name
            saved = out / "sections" / f"{name}.json"
            if resume and saved.exists():
                r = json.loads(saved.read_text())
                if r.get("mode") == mode and not any(c["name"].endswith(" runs") and failed(c)
                                                     for c in r["checks"]):
                    log(f"[validate] {name}: result of an earlier run reused ({saved})")
                    r["reused"] = True
                    results[name] = r
                    if bar is not None:  # not work of this run: no part of the rate
                        bar.total -= 1
                    continue
            log(f"[validate] {name} ({mode}) ...")
            if bar is not None:
                bar.desc = f"validate ({name})"
            r = run_script(name, mode, out)
            guard.raise_if_interrupted()  # a swallowed interrupt: this result is not kept
            saved.parent.mkdir(exist_ok=True)
            saved.write_text(json.dumps(r) + "\n")
            nf = sum(failed(c) for c in r["checks"])
            nk = sum(bool(c.get("known")) for c in r["checks"])
            log(f"[validate] {name}: {len(r['checks']) - nf - nk}/{len(r['checks'])} checks "
                f"passed, {nk} known limitations, {nf} failed, {r['wall_s']:.0f} s")
            results[name] = r
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    results = [results[n] for n in names]
    if external:
        saved = out / "sections" / "external.json"
        current[0] = "external"
        if resume and saved.exists() and json.loads(saved.read_text()).get("mode") == mode:
            log(f"[validate] external: result of an earlier run reused ({saved})")
            r = json.loads(saved.read_text())
            r["reused"] = True
        else:
            t1 = time.perf_counter()
            r = _external(mode, out, external_timeout, log)
            r["wall_s"] = time.perf_counter() - t1
            r["cpu_s"] = 0.0  # (subprocesses in full mode: their CPU time is not counted)
            saved.parent.mkdir(exist_ok=True)
            saved.write_text(json.dumps(jsonable(r)) + "\n")
        results.append(r)
    wall = time.perf_counter() - t0
    n_reused = sum(bool(r.get("reused")) for r in results)
    if n_reused:  # the suite's cost is that of its sections, wherever they ran
        wall = sum(float(r.get("wall_s", 0)) for r in results)
    meta = dict(date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                machine=f"{platform.machine()}, {os.cpu_count()} logical cores, "
                        f"{platform.python_implementation()} {platform.python_version()}",
                wall_s=wall, cpu_s=(sum(float(r.get("cpu_s", 0)) for r in results) if n_reused
                                    else _cpu_s() - c0),
                load_start=load_start, load_end=_load(), reused_sections=n_reused)
    current[0] = "the report"
    report = _write_report(results, mode, out, meta)
    (out / "results.json").write_text(json.dumps(jsonable(dict(meta=meta, mode=mode,
                                                            results=results)), indent=1) + "\n")
    bad = [f"{r['name']}: {c['name']} (value {c['value']}; {c['criterion']})"
           for r in results for c in r["checks"] if failed(c)]
    known = [f"{r['name']}: {c['name']}" for r in results for c in r["checks"]
             if c.get("known")]
    return dict(report=str(report), results=results, failed=bad, known=known, wall_s=wall)


def script_args(ap: argparse.ArgumentParser, argv=None, default_mode: str = "full",
                out_kind: str = "results") -> tuple[str, Path, dict]:
    """Parse the command line of a benchmark or figure script: `ap` (made with
    `argument_default=argparse.SUPPRESS`, so that only the options given appear) gets
    `--quick | --full` (default `default_mode`) and `--out DIR` (default
    `committed(out_kind)`, the committed location).

    **Returns:** `(mode, out, options)` for `run(mode, out, **options)`: `options` holds
    only the options given on the command line."""
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_const", const="quick", dest="mode",
                   help="reduced sizes (a smoke test)")
    g.add_argument("--full", action="store_const", const="full", dest="mode",
                   help="the committed sizes")
    ap.add_argument("--out", type=Path,
                    help=f"output folder (default: the committed one, {committed(out_kind)})")
    opts = vars(ap.parse_args(argv))
    mode = opts.pop("mode", None) or default_mode
    out = opts.pop("out", None) or committed(out_kind)
    return mode, Path(out), opts


def parser(doc: str) -> argparse.ArgumentParser:
    """The parser of a script's command line, described by the first line of its docstring
    `doc`; only the options given appear in what it parses (`argparse.SUPPRESS`)."""
    return argparse.ArgumentParser(description=doc.splitlines()[0],
                                   argument_default=argparse.SUPPRESS)


def settings_parser(doc: str, full: dict, help: dict | None = None) -> argparse.ArgumentParser:
    """`parser(doc)` with one `--name` option per key of `full` (a script's full-mode
    settings), typed like its default (a `None` default takes a string); `help` gives a
    sentence per key."""
    ap = parser(doc)
    for k, v in full.items():
        ap.add_argument("--" + k.replace("_", "-"), type=str if v is None else type(v),
                        help=f"{(help or {}).get(k, k)} (default {v})")
    return ap


def run_main(ap: argparse.ArgumentParser, run, argv=None, out_kind: str = "results",
             exit_on_checks: bool = False) -> int:
    """Parse `argv` with `ap` and `script_args`'s `--quick | --full` and `--out`, then
    `run(mode, out, **options given)`. **Returns:** 0; with `exit_on_checks`, 1 where one
    of the result's `checks` (a dict of booleans) is false."""
    mode, out, opts = script_args(ap, argv, out_kind=out_kind)
    res = run(mode, out, **opts)
    return 0 if not exit_on_checks or all(res["checks"].values()) else 1


def settings_main(doc: str, full: dict, run, argv=None, help: dict | None = None,
                  out_kind: str = "results") -> int:
    """The whole command line of a script whose options are the keys of `full` (its
    full-mode settings): `settings_parser` and `run_main`. **Returns:** 0."""
    return run_main(settings_parser(doc, full, help), run, argv, out_kind)


def machine_info(load0) -> dict:
    """What a benchmark's JSON records of the machine beside its numbers: the load average
    before (`load0`, `os.getloadavg()` at the start) and now, the cores, the architecture,
    and the versions of tumbler_ode and JAX."""
    # JAX on first use, as in `best_time`: the harness itself runs without it
    import jax

    import tumbler_ode

    return dict(load_before=load0, load_after=os.getloadavg(), cpu_count=os.cpu_count(),
                machine=platform.machine(),
                versions=dict(tumbler_ode=tumbler_ode.__version__, jax=jax.__version__))


def output_dirs(mode: str, out: Path | str, figures: Path | str | None = None):
    """The folders of a figure script: `(numbers, figures, suffix)`: numbers under `out`,
    figures under `figures` (default `out`), both created; quick mode names its files
    `*_quick.*` (`suffix`), so a smoke run never overwrites committed outputs."""
    check_mode(mode)
    res_dir = Path(out)
    fig_dir = Path(figures) if figures is not None else res_dir
    fig_dir.mkdir(parents=True, exist_ok=True)
    res_dir.mkdir(parents=True, exist_ok=True)
    return res_dir, fig_dir, "_quick" if mode == "quick" else ""


def settings(mode: str, full: dict, quick: dict, options: dict):
    """A script's settings: `full` (full mode) or `full` updated with `quick` (quick mode),
    then with `options` (keyword arguments of `run`); unknown option names raise
    `TypeError`. **Returns:** an `argparse.Namespace`."""
    check_mode(mode)
    unknown = sorted(set(options) - set(full))
    if unknown:
        raise TypeError(f"unknown option(s) {unknown}: expected some of {sorted(full)}")
    s = dict(full)
    if mode == "quick":
        s.update(quick)
    s.update(options)
    return argparse.Namespace(**s)


def cpu_steal() -> tuple[int, int] | None:
    """`(steal, total)` CPU jiffies of the machine so far (`/proc/stat`), or None: on a
    virtual machine the hypervisor's "steal" is time the host gave to other guests, which
    slows every timing without showing in the load average."""
    try:
        f = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    return (f[7], sum(f[:8])) if len(f) >= 8 else None


def steal_fraction(before, after=None) -> float | None:
    """The fraction of the machine's CPU time stolen by the hypervisor between two
    `cpu_steal()` samples (`after` default: now)."""
    after = cpu_steal() if after is None else after
    if before is None or after is None or after[1] <= before[1]:
        return None
    return (after[0] - before[0]) / (after[1] - before[1])


def best_time(fn, repeats: int) -> float:
    """The least wall time (s) of `repeats` calls of `fn`, each waited for to the end
    (`jax.block_until_ready`): the benchmarks' timing, least disturbed by the machine's load."""
    import jax

    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t)
    return min(ts)


def write_json(path: Path | str, data: dict, indent: int = 1) -> Path:
    """Write a benchmark's or figure's numbers to `path` (folders made), and say so."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=indent) + "\n")
    print(f"  wrote {path}")
    return path


def figures_option(ap: argparse.ArgumentParser) -> None:
    """The `--figures DIR` option of a figure script (default: the committed folder; in
    quick mode, `--out`)."""
    ap.add_argument("--figures", type=Path,
                    help=f"folder of the figures (default: {committed('figures')}; "
                         "quick mode: --out)")


def write_bench(path: Path | str, res: dict) -> dict:
    """Write a benchmark's result `res` (its `machine_info` included) to `path` and print
    the load average before and after. **Returns:** `res`."""
    write_json(path, res, indent=1)
    print("load (1, 5, 15 min) before", res["load_before"], "after", res["load_after"])
    return res


def figure_args(doc: str, argv=None) -> tuple[str, Path, Path]:
    """The command line of a figure script without options of its own: `parser(doc)` with
    `--quick | --full`, `--out DIR` and `--figures DIR` (default: the committed figures
    folder; quick mode, a smoke run, keeps its figures beside its numbers in `--out`).

    **Returns:** `(mode, out, figures)`."""
    ap = parser(doc)
    figures_option(ap)
    mode, out, opts = script_args(ap, argv)
    return mode, out, opts.get("figures", out if mode == "quick" else committed("figures"))


def section(name: str, title: str, mode: str, md: list[str], **fields) -> dict:
    """What a `val_*` / `fig_*` script's `run(mode, out)` returns: its `name`, `title`,
    `mode`, the Markdown of its section (`md`, one line an item) and the other `fields`
    (`figures`, `checks`, `regression`, `numbers`)."""
    return dict(name=name, title=title, mode=mode, markdown="\n".join(md), **fields)


def script_main(name: str, argv=None) -> int:
    """Command line of a single validation script: `python validation/<name>.py
    [--quick | --full] [--out DIR]`; writes that script's section as a report."""
    ap = argparse.ArgumentParser(description=f"validation script {name}")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_const", const="quick", dest="mode")
    g.add_argument("--full", action="store_const", const="full", dest="mode")
    ap.add_argument("--out", default=f"validation_out/{name}")
    a = ap.parse_args(argv)
    res = run_validation(a.mode or "quick", a.out, only=[name])
    print(res["report"])
    for f in res["failed"]:
        print("FAILED:", f)
    return 1 if res["failed"] else 0
