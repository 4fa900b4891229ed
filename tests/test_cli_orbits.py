"""CLI `orbits`, `continue`, `manifolds` (issue 18, item 5): the printed numbers are the
library's (`periodic_orbits.periodic_orbits`, `continuation.continue_orbit`,
`manifolds.manifold` / `homoclinic_points`), and bad options exit with code 2 and one line
naming the option, before any work.

Tiny sizes (period 1, a handful of seeds, short branches): the cost is XLA compilation,
shared within this module (the CLI and the reference calls use the same jitted kernels).
The two `continue` runs are `slow` (the continuation's compilation alone is ~15 s on two
loaded cores); the option checks of `continue` run in the default set."""

from __future__ import annotations

import contextlib
import csv
import io
import json

import numpy as np
import pytest

from tumbler_ode import cli
from tumbler_ode.analysis import continuation as co
from tumbler_ode.analysis import manifolds as mf
from tumbler_ode.analysis import periodic_orbits as po
from tumbler_ode.analysis import stability
from tumbler_ode.core import exact, shells
from tumbler_ode.core.protocol import Protocol

TZ, TX, RBAR, EPS = 90.0, 90.0, 0.7, 0.15
BASE = ["--theta-z-deg", str(TZ), "--theta-x-deg", str(TX), "--rbar", str(RBAR),
        "--eps", str(EPS)]
SEARCH = ["--seeds", "2", "--iterations", "10"]
PROTOCOL = Protocol.symmetric_deg(EPS, TZ, TX)


@pytest.fixture(scope="module")
def orbits_run(tmp_path_factory):
    """`tumbler-ode orbits` on the worked example, period 1 (run once for the module)."""
    path = tmp_path_factory.mktemp("orbits") / "orbits.json"
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(["orbits", *BASE, *SEARCH, "--max-period", "1", "--json", str(path)])
    assert rc == 0, err.getvalue()
    return out.getvalue(), err.getvalue(), json.loads(path.read_text())


@pytest.fixture(scope="module")
def fixed_points(orbits_run):
    """The period-1 orbits the CLI found, re-derived by the library from their points
    (`orbit_report`: Newton polish, trace of the tangent Jacobian, class)."""
    return [po.orbit_report(np.array(d["points"][0]), RBAR, PROTOCOL, 1)
            for d in orbits_run[2]["orbits"]]


def _rows(out: str, first: str):
    """Table rows after the header line starting with `first`, up to the first non-row."""
    lines = out.splitlines()
    i = next(j for j, ln in enumerate(lines) if ln.split()[:1] == [first])
    width = len(lines[i].split())
    rows = []
    for ln in lines[i + 1:]:
        parts = ln.split()
        if len(parts) != width or not parts[0].lstrip("+-").isdigit():
            break
        rows.append(parts)
    return rows


def test_orbits_table_and_json_are_the_library_orbits(orbits_run, fixed_points):
    out, err, doc = orbits_run
    assert err.startswith("estimate: ")  # the cost first
    assert doc["rbar"] == RBAR and doc["theta_z_deg"] == TZ and doc["eps"] == EPS
    rows = _rows(out, "k")
    # the worked example has two fixed points on Rbar 0.7 (closing note of issue 18): one
    # in the bulk, one in the layer cap, both reflection-hyperbolic with trace -6.7356
    assert len(rows) == len(doc["orbits"]) == len(fixed_points) == 2
    assert sorted(bool(d["in_layer"][0]) for d in doc["orbits"]) == [False, True]
    for r, d, o in zip(rows, doc["orbits"], fixed_points, strict=True):
        q = np.array(d["points"])
        # a fixed point of the exact map, on the shell
        np.testing.assert_allclose(exact.period_map(q, PROTOCOL, 1), q, atol=1e-12)
        assert float(shells.shell_label(q[0], EPS)) == pytest.approx(RBAR, abs=1e-10)
        # the printed and written numbers are the library's at that point
        M = po.tangent_jacobian(q[0], RBAR, PROTOCOL, 1)
        assert d["trace"] == pytest.approx(np.trace(M), abs=1e-9) == o.trace
        assert d["det"] == pytest.approx(1.0, abs=1e-9)
        assert d["kind"] == o.kind == stability.classify_trace(np.trace(M)) == r[1]
        assert d["trace"] == pytest.approx(-6.7356, abs=1e-4)
        assert int(r[0]) == d["period"] == 1
        assert float(r[2]) == pytest.approx(d["trace"], abs=1e-6)
        assert r[3] == "-" and d["rotation_number"] is None  # not elliptic
        assert float(r[4]) == pytest.approx(d["residual"], rel=0.06) and d["residual"] <= 1e-12
        np.testing.assert_allclose([float(v) for v in r[5:8]], q[0], atol=1e-6)
        assert r[8] == f"{int(d['in_layer'][0])}/1"
    assert "2 orbit(s) (period 1: 2)" in out


@pytest.mark.slow  # the continuation corrector's compilation: ~15 s on 2 loaded cores
def test_continue_branch_events_csv_plot(fixed_points, tmp_path, capsys):
    o = fixed_points[0]
    pt = ",".join(f"{v:.15g}" for v in o.points[0])
    csv_path, png = tmp_path / "b.csv", tmp_path / "b.png"
    args = ["continue", *BASE, "--period", "1", "--point", pt, "--parameter", "rbar",
            "--stop", "0.68", "--step", "0.01", "--csv", str(csv_path), "--plot", str(png)]
    assert cli.main(args) == 0
    cap = capsys.readouterr()
    assert cap.err.startswith("estimate: ")
    ref = co.continue_orbit(o.points[0], RBAR, PROTOCOL, 1, "rbar", stop=0.68, step=0.01)
    rows = _rows(cap.out, "i")
    assert len(rows) == len(ref.values) >= 2
    np.testing.assert_allclose([float(r[1]) for r in rows], ref.values, atol=1e-6)
    np.testing.assert_allclose([float(r[2]) for r in rows], ref.trace, atol=1e-6)
    assert [r[-1] for r in rows] == list(ref.kind)
    assert float(rows[-1][1]) == pytest.approx(0.68, abs=1e-9)
    assert f"events ({len(ref.events)}):" in cap.out and ref.stopped in cap.out
    with open(csv_path) as f:
        body = [ln for ln in f if not ln.startswith("#")]
    table = list(csv.DictReader(body))
    np.testing.assert_allclose([float(r["trace"]) for r in table], ref.trace, rtol=1e-10)
    np.testing.assert_allclose([[float(r[c]) for c in "xyz"] for r in table], ref.points,
                               atol=1e-11)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow  # (compiles the continuation when run alone)
def test_continue_from_search_picks_kind(fixed_points, capsys):
    """Without --point the start is the --index-th orbit of the search of that --kind."""
    args = ["continue", *BASE, *SEARCH, "--period", "1", "--kind", "hyperbolic",
            "--stop", "0.69", "--step", "0.01"]
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    hyp = [o for o in fixed_points if abs(o.trace) > 2]
    assert f"orbit 0 of {len(hyp)} hyperbolic found" in out
    assert f"trace {hyp[0].trace:.6f}" in out
    # there is no elliptic fixed point here: a one-line error, exit code 2
    args[args.index("hyperbolic")] = "elliptic"
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("tumbler-ode: error: no elliptic orbit of --period 1")


def test_manifolds_lengths_and_npz(fixed_points, tmp_path, capsys):
    o = next(o for o in fixed_points if abs(o.trace) > 2 and not o.in_layer[0])
    pt = ",".join(f"{v:.17g}" for v in o.points[0])
    npz = tmp_path / "m.npz"
    args = ["manifolds", *BASE, "--point", pt, "--side", "1", "--arclength", "0.3",
            "--max-spacing", "0.02", "--npz", str(npz)]
    assert cli.main(args) == 0
    cap = capsys.readouterr()
    assert cap.err.startswith("estimate: ")
    data = np.load(npz)
    refs = {}
    for kind in ("unstable", "stable"):
        ref = refs[kind] = mf.manifold(o.points[0], RBAR, PROTOCOL, 1, kind, 1,
                                       arclength=0.3, max_spacing=0.02)
        row = next(ln.split() for ln in cap.out.splitlines() if ln.startswith(kind + " "))
        assert float(row[2]) == pytest.approx(ref.eigenvalue, abs=1e-6)
        assert int(row[3]) == len(ref.points)
        assert float(row[4]) == pytest.approx(ref.arclength, abs=1e-4)
        assert float(row[5]) <= 0.02 + 1e-5  # the spacing kept
        np.testing.assert_allclose(data[f"{kind}_plus"], ref.points, atol=1e-13)
        # every manifold point stays on the shell (the map preserves shells)
        np.testing.assert_allclose(shells.shell_label(ref.points, EPS), RBAR, atol=1e-9)
    homs = mf.homoclinic_points(refs["unstable"], refs["stable"], max_points=3)
    assert f"homoclinic points ({len(homs)}):" in cap.out
    assert data["homoclinic"].shape == (len(homs), 3)


BAD = [
    (["orbits", "--rbar", "0.1"], "--rbar"),
    (["orbits", "--theta-z-deg", "-5"], "--theta-z-deg"),
    (["orbits", "--theta-x-deg", "nan"], "--theta-x-deg"),
    (["orbits", "--eps", "1.5"], "--eps"),
    (["orbits", "--max-period", "0"], "--max-period"),
    (["orbits", "--seeds", "0"], "--seeds"),
    (["orbits", "--tol", "-1"], "--tol"),
    (["orbits", "--json", "out.txt"], "--json"),
    (["orbits", "--json", "/dev/null/o.json"], "--json"),  # inside a non-folder
    (["continue", "--stop", "0.1"], "--stop"),  # below eps: rbar in (eps, 1)
    (["continue", "--stop", "1.2"], "--stop"),
    (["continue"], "--stop"),  # required
    (["continue", "--parameter", "eps", "--stop", "0.8"], "--stop"),  # eps < rbar
    (["continue", "--parameter", "theta-z", "--stop", "-10"], "--stop"),
    (["continue", "--parameter", "omega", "--stop", "1"], "--parameter"),
    (["continue", "--stop", "0.6", "--step", "0"], "--step"),
    (["continue", "--stop", "0.6", "--kind", "spiral"], "--kind"),
    (["continue", "--stop", "0.6", "--point", "1,2"], "--point"),
    (["continue", "--stop", "0.6", "--point", "0,0.5,0"], "--point"),  # above the surface
    (["continue", "--stop", "0.6", "--plot", "b.pdf"], "--plot"),
    (["continue", "--stop", "0.6", "--csv", "b.txt"], "--csv"),
    (["continue", "--stop", "0.6", "--index", "-1"], "--index"),
    (["manifolds", "--side", "0"], "--side"),
    (["manifolds", "--arclength", "-1"], "--arclength"),
    (["manifolds", "--max-spacing", "0"], "--max-spacing"),
    (["manifolds", "--npz", "m.txt"], "--npz"),
    (["manifolds", "--period", "0"], "--period"),
]


@pytest.mark.parametrize("args, name", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_options_exit_2_naming_the_option(args, name, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(args) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tumbler-ode: error: "), cap.err
    assert name in lines[0], lines[0]
    assert "estimate:" not in cap.err and "Traceback" not in cap.err  # refused before work
    assert not list(tmp_path.iterdir())  # nothing written


def test_point_of_a_lower_period_is_refused(fixed_points, capsys):
    """A --point whose orbit has minimal period 1 given as --period 2: exit 2 (after the
    estimate: the Newton run is the work), one line naming --point and --period."""
    pt = ",".join(f"{v:.17g}" for v in fixed_points[0].points[0])
    assert cli.main(["manifolds", *BASE, "--point", pt, "--period", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("tumbler-ode: error: --point") and "--period 2" in err[-1]
