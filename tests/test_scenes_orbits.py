"""The dynamics outputs of a scene (`tumbler_ode.scenes.outputs.orbits`): periodic orbits,
their continuation and manifolds against the library, one shared search.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from scene_helpers import SCENES, SMALL_FOR, expected_files, forbid, forbid_integrators, written

from tumbler_ode import scenes
from tumbler_ode.core import exact, shells
from tumbler_ode.core.protocol import Protocol

#: A small scene of the worked example ((90, 90) deg, Rbar 0.7, eps 0.15): the period-1
#: search only (one compilation of the search batch), a short branch of the
#: reflection-hyperbolic fixed point in Rbar, short manifolds of the same point.
ORBIT_RAW = {
    "tumbler": {"eps": 0.15},
    "protocol": {"theta_z_deg": 90.0, "theta_x_deg": 90.0, "periods": 1},
    "tracers": {"kind": "shell", "rbar": 0.7},
    "outputs": {"orbits": {"max_period": 1, "seeds": 16},
                "branch": {"period": 1, "kind": "hyperbolic", "stop": 0.68, "step": 0.01},
                "manifolds": {"period": 1, "arclength": 0.3, "max_homoclinic": 1}},
}


def _read_branch_csv(path):
    lines = path.read_text().splitlines()
    events = [ln for ln in lines if ln.startswith("#")]
    rows = list(csv.DictReader([ln for ln in lines if not ln.startswith("#")]))
    return events, rows


def test_orbits_output_small_run_matches_the_library(tmp_path):
    from tumbler_ode.analysis import periodic_orbits as po

    raw = json.loads(json.dumps(ORBIT_RAW))
    raw["outputs"] = {"orbits": {"max_period": 1, "seeds": 16, "plot": False}}
    s = scenes.parse_scene(raw, "orbits.toml")
    res = scenes.run_scene(s, tmp_path)
    assert written(res.directory) == {"orbits.json", "orbits.csv", "manifest.json"}
    p = Protocol.symmetric_deg(0.15, 90.0, 90.0)
    ref = po.periodic_orbits(0.7, p, 1, seeds=16)
    doc = json.loads((res.directory / "orbits.json").read_text())
    assert len(doc["orbits"]) == len(ref) == 2
    for got, o in zip(doc["orbits"], ref, strict=True):
        assert got["period"] == o.period == 1 and got["kind"] == o.kind
        assert got["trace"] == o.trace and got["det"] == o.det
        np.testing.assert_array_equal(got["points"], o.points)
        q = np.asarray(got["points"])
        assert np.max(np.abs(np.asarray(exact.period_map(q, p, 1)) - q)) <= 1e-12
    # the bulk-zone point and the layer-cap point of the worked example (trace -6.7356,
    # docs/SCENES.md)
    assert [o["in_layer"] for o in doc["orbits"]] == [[False], [True]]
    assert doc["orbits"][0]["trace"] == pytest.approx(-6.7356, abs=1e-4)
    rows = list(csv.DictReader((res.directory / "orbits.csv").read_text().splitlines()))
    assert [float(r["trace"]) for r in rows] == [o.trace for o in ref]
    assert [float(r["x"]) for r in rows] == [float(o.points[0, 0]) for o in ref]


@pytest.mark.slow  # compiles the search, the continuation corrector and the manifold map
def test_orbit_outputs_small_run_match_the_library(monkeypatch, tmp_path):
    from tumbler_ode.analysis import continuation as co
    from tumbler_ode.analysis import manifolds as mf
    from tumbler_ode.analysis import periodic_orbits as po

    calls = []
    real = po.periodic_orbits
    monkeypatch.setattr(po, "periodic_orbits", lambda *a, **k: calls.append(a[2]) or real(*a, **k))
    forbid_integrators(monkeypatch)
    s = scenes.parse_scene(json.loads(json.dumps(ORBIT_RAW)), "orbits.toml")
    steps = scenes.plan_scene(s)
    assert [st.name for st in steps] == ["orbits", "branch", "manifolds"]
    assert not any(st.integrator for st in steps)
    assert "reused" in steps[1].computes and "reused" in steps[2].computes
    res = scenes.run_scene(s, tmp_path)
    assert written(res.directory) == expected_files(steps) == set(res.files)
    assert calls == [1]   # one search, shared by the three outputs
    monkeypatch.setattr(po, "periodic_orbits", real)
    p = Protocol.symmetric_deg(0.15, 90.0, 90.0)
    ref = po.periodic_orbits(0.7, p, 1, seeds=16)
    # orbits.json / orbits.csv: every orbit of the library search, the same numbers
    doc = json.loads((res.directory / "orbits.json").read_text())
    assert len(doc["orbits"]) == len(ref) == 2
    for got, o in zip(doc["orbits"], ref, strict=True):
        assert got["period"] == o.period == 1 and got["kind"] == o.kind
        assert got["kind"] == "reflection-hyperbolic"
        assert got["trace"] == o.trace and got["det"] == o.det
        np.testing.assert_array_equal(got["points"], o.points)
        assert got["residual"] <= 1e-12 and got["rotation_number"] is None
        q = np.asarray(got["points"])
        assert np.max(np.abs(np.asarray(exact.period_map(q, p, 1)) - q)) <= 1e-12
    assert doc["orbits"][0]["trace"] == pytest.approx(-6.7356, abs=1e-4)  # the worked example's
    rows = list(csv.DictReader((res.directory / "orbits.csv").read_text().splitlines()))
    assert [float(r["trace"]) for r in rows] == [o.trace for o in ref]
    # branch.csv: the library's branch from the same start, parameter in the user's units
    hyp = [o for o in ref if o.kind in ("hyperbolic", "reflection-hyperbolic")]
    b = co.continue_orbit(hyp[0].points[0], 0.7, p, 1, "rbar", stop=0.68, step=0.01)
    events, brows = _read_branch_csv(res.directory / "branch.csv")
    assert len(brows) == len(b.values) and b.stopped == "reached stop"
    np.testing.assert_array_equal([float(r["rbar"]) for r in brows], b.values)
    np.testing.assert_array_equal([float(r["trace"]) for r in brows], b.trace)
    assert [r["kind"] for r in brows] == list(b.kind)
    assert max(float(r["residual"]) for r in brows) <= 1e-11
    assert float(brows[-1]["rbar"]) == pytest.approx(0.68, abs=1e-12)
    assert len(events) == len(b.events)
    # manifolds.npz: the library's four branches of the same point
    z = np.load(res.directory / "manifolds.npz")
    np.testing.assert_array_equal(z["point"], hyp[0].points[0])
    for kd in ("unstable", "stable"):
        for sd, nm in ((1, "plus"), (-1, "minus")):
            m = mf.manifold(hyp[0].points[0], 0.7, p, 1, kd, sd, arclength=0.3)
            np.testing.assert_array_equal(z[f"{kd}_{nm}"], m.points)
            np.testing.assert_array_equal(z[f"t_{kd}_{nm}"], m.t)
            lab = np.asarray(shells.shell_label(m.points, 0.15))
            # on the shell to round-off (6.7e-16 measured; 6.7e-9 before the fundamental
            # domain was put back onto the shell: the tangent line's offset s0^2 / 2 Rbar)
            assert np.max(np.abs(lab - 0.7)) <= 1e-13
    man = json.loads((res.directory / "manifest.json").read_text())
    summ = {st["name"]: st["summary"] for st in man["steps"]}
    assert summ["orbits"]["per_period"] == {"1": 2} and summ["orbits"]["search_reused"] is False
    assert summ["branch"]["stopped"] == "reached stop"
    assert summ["manifolds"]["homoclinic_points"] == []   # arclength 0.3: too short
    assert set(summ["manifolds"]["branches"]) == {"unstable +1", "unstable -1", "stable +1",
                                                  "stable -1"}


def test_orbit_output_asks_for_an_orbit_that_is_not_there(tmp_path):
    raw = json.loads(json.dumps(ORBIT_RAW))
    raw["outputs"] = {"branch": {"period": 1, "kind": "elliptic", "stop": 0.68}}
    s = scenes.parse_scene(raw, "orbits.toml")
    with pytest.raises(scenes.SceneError, match=r"^orbits.toml: \[outputs.branch\] period: no "
                       "elliptic orbit of period 1"):
        scenes.run_scene(s, tmp_path)
    assert not (tmp_path / "orbits").exists()
    raw["outputs"] = {"manifolds": {"period": 1, "index": 5}}
    with pytest.raises(scenes.SceneError, match=r"\[outputs.manifolds\] index: 5, but only 2"):
        scenes.run_scene(scenes.parse_scene(raw, "orbits.toml"), tmp_path)


@pytest.mark.parametrize("name", ["fig2b", "pwi_exceptional_set"])
def test_scene_without_orbit_outputs_never_searches_continues_or_grows(name, monkeypatch,
                                                                       tmp_path):
    from tumbler_ode.analysis import continuation as co
    from tumbler_ode.analysis import manifolds as mf
    from tumbler_ode.analysis import periodic_orbits as po

    forbid(monkeypatch, po, ["periodic_orbits", "shell_newton", "orbit_report"])
    forbid(monkeypatch, co, ["continue_orbit"])
    forbid(monkeypatch, mf, ["manifold", "homoclinic_points"])
    s = scenes.load_scene(SCENES / f"{name}.toml", SMALL_FOR[name])
    assert not {"orbits", "branch", "manifolds"} & {st.name for st in scenes.plan_scene(s)}
    scenes.run_scene(s, tmp_path)


def test_orbit_example_scene_plans_one_shared_search():
    s = scenes.load_scene(SCENES / "orbits_90_90.toml")
    steps = scenes.plan_scene(s)
    assert [st.name for st in steps] == ["orbits", "branch", "manifolds"]
    assert steps[0].maps > 0 and "reused" in steps[1].computes and "reused" in steps[2].computes
    assert s.outputs["branch"] == {"period": 2, "kind": "elliptic", "index": 0,
                                   "parameter": "rbar", "stop": 0.5, "step": 0.01,
                                   "max_steps": 2000, "seeds": 16, "plot": True}
    text = scenes.format_plan(s, steps)
    assert "no integrator is built" in text


@pytest.mark.slow  # the full example scene (periods 1..2, the branch to 0.5, arclength 4)
def test_orbit_example_scene_worked_example(tmp_path):
    s = scenes.load_scene(SCENES / "orbits_90_90.toml")
    res = scenes.run_scene(s, tmp_path)
    doc = json.loads((res.directory / "orbits.json").read_text())
    kinds = sorted((o["period"], o["kind"]) for o in doc["orbits"])
    assert kinds == [(1, "reflection-hyperbolic")] * 2 + [(2, "elliptic")] * 2
    ell = [o for o in doc["orbits"] if o["period"] == 2]
    assert ell[0]["trace"] == pytest.approx(-1.5503, abs=1e-4)
    _, rows = _read_branch_csv(res.directory / "branch.csv")
    tr = np.array([float(r["trace"]) for r in rows])
    assert float(rows[-1]["rbar"]) == pytest.approx(0.5, abs=1e-12)
    assert np.all(np.abs(tr) < 2) and {r["kind"] for r in rows} == {"elliptic"}
    man = json.loads((res.directory / "manifest.json").read_text())
    hp = {st["name"]: st["summary"] for st in man["steps"]}["manifolds"]["homoclinic_points"]
    assert hp and all(h["gap"] < 1e-8 and h["angle"] > 0.1 for h in hp)
