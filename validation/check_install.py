"""Install check: the package installs beside another in-range release of jax and keeps it.

`pyproject.toml` gives compatible ranges (`jax>=0.10,<0.11`); `constraints.txt` pins the
tested versions. This script checks the ranges for real, with the package index that pip
is configured for:

1. create a fresh virtual environment in a temporary folder (`python -m venv`);
2. install there an in-range jax/jaxlib release *other* than the pinned one (by default the
   newest such release; full mode: each of them in turn), as a user's environment would
   already have it;
3. `pip install <the package>` from a copy of the committed tree (`git archive HEAD`), with
   no constraints file and no extras;
4. record the jax/jaxlib versions before and after, every package pip changed or removed
   (none may be jax or jaxlib), `pip check`, and run a tiny exact check with that jax:
   `exact.period_map` of three points over two periods of (45 deg, 65 deg, eps 0.15)
   against a 50-digit mpmath value (`tumbler_ode.core.mpref`, stored below) and a period-1
   point of (180 deg, 180 deg, Rbar 0.62, eps 0.15) mapped onto itself.

For contrast it also records what pip picks for jax when nothing is installed (a dry-run
resolution that ignores the installed packages): the pinned release, so keeping the other
release is pip honouring the range, not the only choice available.

Quick mode stops after step 2 and a dry run of step 3 (`pip install --dry-run --report`):
it shows whether pip *would* change jax, without installing the package or importing it.

Writes `<out>/install_check.json` (`run(mode, out)`; the command line's default `out` is the
committed `validation/results/`; quick mode writes `install_check_quick.json`).

Usage: `python validation/check_install.py [--quick | --full] [--out DIR] [--jax VERSION]`
(default `--full`).
Needs the package index (the network or a configured mirror); raises `RegistryUnreachable`
when `pip index versions jax` cannot reach it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import harness as V
import numpy as np

NAME = "check_install"
TITLE = "Install beside another in-range jax release: pip keeps it"

#: Three points, two periods of `Protocol(0.15, 0.15, deg2rad(45), deg2rad(65))`, and the
#: result of `mpref.period_map(POINTS, that protocol, periods=2)`
#: (50 digits, rounded to float64); `_verify_reference` recomputes it where mpmath is
#: installed.
POINTS = [[0.3, -0.4, 0.2], [-0.5, -0.6, 0.1], [0.05, -0.9, -0.3]]
REFERENCE = [[-0.3260876680204025, -0.28043197354963806, 0.32407520882670254],
             [0.7537643091738248, -0.11554511252354288, -0.19618535416189598],
             [0.5835606517553038, -0.2999667909059736, 0.687005742389754]]
#: The elliptic period-1 point of (180 deg, 180 deg), Rbar 0.62, eps 0.15
#: (`validation/results/dynamics_periodic_points.json`, Newton residual 1.2e-16).
FIXED_POINT = [-0.3526864356631629, -0.3682723940216366, 0.3526864356631626]

#: Run inside the new environment with its python: prints one JSON line.
_PROBE = r"""
import json, sys
import numpy as np
import jax, jaxlib
import tumbler_ode
from tumbler_ode import Protocol
from tumbler_ode.core import exact
pts, ref, fp = (np.array(v) for v in json.loads(sys.argv[1]))
q = np.asarray(exact.period_map(pts, Protocol(0.15, 0.15, np.deg2rad(45.0), np.deg2rad(65.0)), 2))
f = np.asarray(exact.period_map(fp[None], Protocol.symmetric_deg(0.15, 180.0, 180.0), 1))[0]
print(json.dumps(dict(jax=jax.__version__, jaxlib=jaxlib.__version__,
                      tumbler_ode=tumbler_ode.__version__, backend=jax.default_backend(),
                      x64=bool(jax.config.jax_enable_x64), dtype=str(q.dtype),
                      max_abs_err_vs_mpmath=float(np.abs(q - ref).max()),
                      fixed_point_residual=float(np.abs(f - fp).max()))))
"""


class RegistryUnreachable(RuntimeError):
    """`pip index versions` could not reach the package index."""


def _repo() -> Path:
    return Path(__file__).resolve().parents[1]


def _tolerance() -> float:
    """The round-off tolerance of the exact map (`GROUP_ATOL` of `tests/helpers.py`)."""
    sys.path.insert(0, str(_repo() / "tests"))
    try:
        from helpers import GROUP_ATOL
    finally:
        sys.path.pop(0)
    return float(GROUP_ATOL)


def _sh(cmd, timeout=900, env=None, check=True) -> subprocess.CompletedProcess:
    p = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout,
                       env=env)
    if check and p.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed ({p.returncode}):\n"
                           f"{(p.stdout + p.stderr)[-3000:]}")
    return p


def _spec(name: str) -> str:
    """The dependency specifier of `name` in pyproject.toml (e.g. `>=0.10,<0.11`)."""
    import tomllib

    deps = tomllib.loads((_repo() / "pyproject.toml").read_text())["project"]["dependencies"]
    for d in deps:
        m = re.match(rf"^{re.escape(name)}\s*([<>=!~].*)$", d.strip())
        if m:
            return m.group(1).replace(" ", "")
    raise KeyError(name)


def _pinned(name: str) -> str:
    for line in (_repo() / "constraints.txt").read_text().splitlines():
        if line.lower().startswith(f"{name.lower()}=="):
            return line.split("==", 1)[1].strip()
    raise KeyError(name)


def index_versions(name: str, python=sys.executable) -> list[str]:
    """Releases of `name` on the configured index (`pip index versions`), newest first."""
    try:
        p = _sh([python, "-m", "pip", "index", "versions", name, "--disable-pip-version-check"],
                timeout=120, check=False)
    except subprocess.TimeoutExpired as e:
        raise RegistryUnreachable(f"pip index versions {name}: no answer in 120 s") from e
    m = re.search(r"Available versions:\s*(.+)", p.stdout)
    if p.returncode != 0 or not m:
        raise RegistryUnreachable(f"pip index versions {name} failed ({p.returncode}): "
                                  f"{(p.stdout + p.stderr).strip()[-400:]}")
    return [v.strip() for v in m.group(1).split(",")]


def in_range_alternatives(python=sys.executable) -> dict:
    """The jax releases in pyproject's range that also have a jaxlib of the same version,
    other than the pinned one (newest first)."""
    from packaging.specifiers import SpecifierSet

    spec = SpecifierSet(_spec("jax")) & SpecifierSet(_spec("jaxlib"))
    jl = set(index_versions("jaxlib", python))
    cand = [v for v in index_versions("jax", python) if v in spec and v in jl]
    pinned = _pinned("jax")
    return dict(spec=str(spec), pinned=pinned, in_range=cand,
                others=[v for v in cand if v != pinned])


def _source_copy(dest: Path) -> str:
    """The committed tree (`git archive HEAD`) unpacked in `dest`; returns the commit."""
    repo = _repo()
    commit = _sh(["git", "-C", repo, "rev-parse", "--short", "HEAD"]).stdout.strip()
    arch = dest.parent / "src.tar"
    _sh(["git", "-C", repo, "archive", "--format=tar", "-o", arch, "HEAD"])
    dest.mkdir()
    shutil.unpack_archive(arch, dest)
    dirty = _sh(["git", "-C", repo, "status", "--porcelain", "--", "pyproject.toml",
                 "tumbler_ode"]).stdout.strip()
    return commit + (" (working tree differs from HEAD in pyproject.toml/tumbler_ode: "
                     "HEAD was installed)" if dirty else "")


def _packages(py) -> dict:
    out = _sh([py, "-m", "pip", "list", "--format=json", "--disable-pip-version-check"]).stdout
    return {d["name"].lower().replace("_", "-"): d["version"] for d in json.loads(out)}


def _diff(before: dict, after: dict) -> dict:
    return dict(changed={k: [before[k], after[k]] for k in before
                         if k in after and before[k] != after[k]},
                removed=sorted(k for k in before if k not in after),
                added={k: after[k] for k in after if k not in before})


def _dry_run(py, src, extra=()) -> dict:
    """What `pip install src` would install (`--dry-run --report`): name -> version."""
    rep = Path(tempfile.mkstemp(suffix=".json")[1])
    try:
        _sh([py, "-m", "pip", "install", "--dry-run", "--quiet", "--disable-pip-version-check",
             "--report", rep, *extra, src])
        data = json.loads(rep.read_text())
    finally:
        rep.unlink(missing_ok=True)
    return {d["metadata"]["name"].lower().replace("_", "-"): d["metadata"]["version"]
            for d in data.get("install", [])}


def check_one(jax_version: str, mode: str, work: Path, src: Path) -> dict:
    """Steps 1-4 for one preinstalled jax/jaxlib release."""
    env_dir = work / f"venv-jax-{jax_version}"
    t0 = time.perf_counter()
    _sh([sys.executable, "-m", "venv", env_dir])
    py = env_dir / "bin" / "python"
    _sh([py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "-U", "pip"])
    tm = {"venv": time.perf_counter() - t0}
    t = time.perf_counter()
    _sh([py, "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
         f"jax=={jax_version}", f"jaxlib=={jax_version}"])
    tm["preinstall_jax"] = time.perf_counter() - t
    before = _packages(py)
    rec = dict(preinstalled=f"jax=={jax_version} jaxlib=={jax_version}",
               pip=_sh([py, "-m", "pip", "--version"]).stdout.split(" from ")[0],
               jax_before=before.get("jax"), jaxlib_before=before.get("jaxlib"))
    t = time.perf_counter()
    plan = _dry_run(py, src)
    tm["dry_run"] = time.perf_counter() - t
    rec["dry_run_would_install"] = plan
    rec["dry_run_keeps_jax"] = "jax" not in plan and "jaxlib" not in plan
    if mode == "quick":
        rec.update(seconds=tm, passed=rec["dry_run_keeps_jax"])
        return rec
    t = time.perf_counter()
    inst = _sh([py, "-m", "pip", "install", "--disable-pip-version-check", src], timeout=1800)
    tm["install_package"] = time.perf_counter() - t
    after = _packages(py)
    diff = _diff(before, after)
    log = inst.stdout + inst.stderr
    rec.update(jax_after=after.get("jax"), jaxlib_after=after.get("jaxlib"), **diff,
               pip_uninstalled=re.findall(r"Uninstalling (\S+):", log),
               install_log_tail=log.strip().splitlines()[-3:])
    chk = _sh([py, "-m", "pip", "check", "--disable-pip-version-check"], check=False)
    rec["pip_check"] = dict(rc=chk.returncode, output=(chk.stdout + chk.stderr).strip())
    t = time.perf_counter()
    # run from the temp folder, so that the installed package is imported, not the checkout
    probe = _sh([py, "-c", _PROBE, json.dumps([POINTS, REFERENCE, FIXED_POINT])],
                env=dict(os.environ, PYTHONPATH=""))
    tm["import_and_check"] = time.perf_counter() - t
    rec["probe"] = json.loads(probe.stdout.strip().splitlines()[-1])
    tol = _tolerance()
    rec["tolerance"] = tol
    kept = (rec["jax_after"] == jax_version and rec["jaxlib_after"] == jax_version
            and not {"jax", "jaxlib"} & (set(diff["changed"]) | set(diff["removed"])))
    rec["kept_jax"] = kept
    rec["passed"] = bool(kept and rec["dry_run_keeps_jax"] and chk.returncode == 0
                         and rec["probe"]["jax"] == jax_version
                         and rec["probe"]["max_abs_err_vs_mpmath"] <= tol
                         and rec["probe"]["fixed_point_residual"] <= tol)
    rec["seconds"] = tm
    return rec


def _verify_reference() -> float | None:
    """Recompute `REFERENCE` with mpmath where it is installed (the dev environment)."""
    try:
        from tumbler_ode.core import mpref
        from tumbler_ode.core.protocol import Protocol
    except ImportError:
        return None
    r = mpref.period_map(np.array(POINTS), Protocol(0.15, 0.15, np.deg2rad(45.0),
                                                    np.deg2rad(65.0)), periods=2)
    return float(np.abs(np.asarray(r, dtype=float) - np.array(REFERENCE)).max())


def run(mode: str, out: Path, *, jax_versions: list[str] | None = None) -> dict:
    """The install check (module docstring); writes `out/install_check.json`
    (`install_check_quick.json` in quick mode)."""
    V.check_mode(mode)
    out = Path(out)
    t0 = time.perf_counter()
    load0 = os.getloadavg()
    alt = in_range_alternatives()
    if jax_versions is None:
        jax_versions = alt["others"] if mode == "full" else alt["others"][:1]
    if not jax_versions:
        raise RuntimeError(f"no in-range jax release other than the pinned {alt['pinned']} "
                           f"(range {alt['spec']}, in range: {alt['in_range']})")
    res = dict(name=NAME, title=TITLE, mode=mode, range=alt, checks=[],
               reference_vs_mpmath_now=_verify_reference(),
               python=platform.python_version(), machine=platform.machine(),
               date=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    with tempfile.TemporaryDirectory(prefix="tumbler_install_") as tmp:
        work = Path(tmp)
        src = work / "src"
        res["installed_commit"] = _source_copy(src)
        # what pip picks with nothing installed: a throwaway venv, resolution only
        base = work / "venv-empty"
        _sh([sys.executable, "-m", "venv", base])
        _sh([base / "bin" / "python", "-m", "pip", "install", "--quiet",
             "--disable-pip-version-check", "-U", "pip"])
        fresh = _dry_run(base / "bin" / "python", src)
        res["fresh_env_resolves_to"] = dict(jax=fresh.get("jax"), jaxlib=fresh.get("jaxlib"))
        for v in V.sweep(jax_versions, "check_install: JAX versions", unit="version"):
            res["checks"].append(check_one(v, mode, work, src))
            print(json.dumps(res["checks"][-1], indent=1), flush=True)
    res["passed"] = all(c["passed"] for c in res["checks"])
    res["wall_s"] = time.perf_counter() - t0
    res["load_before_after"] = [load0, os.getloadavg()]
    out.mkdir(parents=True, exist_ok=True)
    path = out / ("install_check_quick.json" if mode == "quick" else "install_check.json")
    path.write_text(json.dumps(res, indent=1) + "\n")
    res["files"] = [str(path)]
    return res


def main(argv=None) -> int:
    """`python validation/check_install.py [--quick | --full] [--out DIR] [--jax VERSION]`"""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 argument_default=argparse.SUPPRESS)
    ap.add_argument("--jax", action="append", dest="jax_versions",
                    help="preinstall this jax/jaxlib release (repeatable; default: full mode "
                         "each in-range release other than the pinned one, quick mode the "
                         "newest)")
    mode, out, opts = V.script_args(ap, argv)
    res = run(mode, out, **opts)
    print("PASSED" if res["passed"] else "FAILED", res["files"][0])
    return 0 if res["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
