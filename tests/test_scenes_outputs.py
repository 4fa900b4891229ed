"""The outputs of a scene (`tumbler_ode.scenes.outputs`): the registry, and what each output
computes and keeps (an intensity-only scene streams, a Poincare section advects only its
seeds, a pattern keeps only the final positions), the FTLE and trajectory outputs.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scene_helpers import SCENES, base_scene, forbid, forbid_integrators, written

from tumbler_ode import scenes
from tumbler_ode.analysis import mixing
from tumbler_ode.core import exact, shells
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.scenes import engine


def test_output_registry_one_final_class_per_output_kind():
    """`OUTPUTS`: one final `Output` subclass per output kind, in the order of the SCHEMA;
    every planned step is run by the output that planned it."""
    assert list(scenes.OUTPUTS) == list(scenes.OUTPUT_KINDS)
    for name, cls in scenes.OUTPUTS.items():
        assert issubclass(cls, scenes.Output) and cls.name == name
        assert getattr(cls, "__final__", False) and not cls.__subclasses__()
    for f in sorted(SCENES.glob("*.toml")):
        s = scenes.load_scene(f)
        for st in scenes.plan_scene(s):
            assert type(st.output) is scenes.OUTPUTS[st.name]
            assert "output" not in st.as_dict()


def test_intensity_only_scene_streams_and_stores_no_trajectory(monkeypatch, tmp_path):
    calls = []
    real = mixing.intensity_curve
    monkeypatch.setattr(mixing, "intensity_curve", lambda *a, **k: calls.append(k) or real(*a, **k))
    forbid(monkeypatch, exact, ["trajectory"])
    forbid(monkeypatch, engine.Engine, ["trajectory"])
    forbid_integrators(monkeypatch)
    s = scenes.parse_scene(base_scene(), "scene.toml")
    res = scenes.run_scene(s, tmp_path)
    assert calls == [dict(N=4, M=2)]
    assert written(res.directory) == {"intensity.csv", "intensity_fit.json", "manifest.json"}
    assert "no trajectory" in scenes.plan_scene(s)[0].stores


def test_intensity_x_first_runs_the_one_kernel(monkeypatch, tmp_path):
    """x-rotation first: the protocol's order goes into the one compiled kernel (no
    period-by-period engine), and I(n) matches an explicit composition of exact rotations
    (x, then z)."""
    forbid(monkeypatch, engine.Engine, ["advance"])
    forbid(monkeypatch, exact, ["trajectory"])
    s = scenes.parse_scene(base_scene(protocol={"theta_z_deg": 45.0, "theta_x_deg": 65.0,
                                           "periods": 3, "order": "xz"}), "scene.toml")
    res = scenes.run_scene(s, tmp_path)
    I = np.loadtxt(res.directory / "intensity.csv", delimiter=",", skiprows=1)[:, 1]

    pts, gray = shells.seed_tracers(0.5, 0.15, 4, 2)
    ref = [float(mixing.intensity(pts, gray, 0.5, 0.15, 4))]
    for _ in range(3):
        pts = exact.rotate(exact.rotate(pts, "x", 0.15, s.theta_x), "z", 0.15, s.theta_z)
        ref.append(float(mixing.intensity(pts, gray, 0.5, 0.15, 4)))
    np.testing.assert_allclose(I, ref, rtol=0, atol=1e-12)


def test_poincare_only_scene_advects_only_its_seeds(monkeypatch, tmp_path):
    shapes = []
    real = exact.trajectory
    monkeypatch.setattr(exact, "trajectory",
                        lambda p, *a, **k: shapes.append(np.shape(p)) or real(p, *a, **k))
    forbid(monkeypatch, exact, ["period_map"])
    forbid(monkeypatch, mixing, ["intensity_curve", "intensity_curve_batch"])
    forbid_integrators(monkeypatch)
    s = scenes.parse_scene(base_scene(outputs={"poincare": {"seeds": 5, "periods": 7}}),
                           "scene.toml")
    (step,) = scenes.plan_scene(s)
    assert (step.points, step.periods, step.maps) == (5, 7, 70)
    res = scenes.run_scene(s, tmp_path)
    assert shapes == [(5, 3)]
    assert written(res.directory) == {"poincare.npz", "poincare.png", "manifest.json"}


def test_pattern_keeps_only_final_positions(monkeypatch, tmp_path):
    shapes = []
    real = exact.period_map
    monkeypatch.setattr(exact, "period_map",
                        lambda p, *a, **k: shapes.append((np.shape(p), a[-1])) or real(p, *a, **k))
    forbid(monkeypatch, exact, ["trajectory"])
    s = scenes.parse_scene(base_scene(outputs={"pattern": {"M": 3, "periods": 4,
                                                      "save_points": True}}), "scene.toml")
    res = scenes.run_scene(s, tmp_path)
    assert shapes == [((4 * 4 * 9, 3), 4)]
    z = np.load(res.directory / "pattern.npz")
    assert z["points"].shape == (144, 3)


def test_ftle_output(tmp_path, monkeypatch):
    forbid_integrators(monkeypatch)
    s = scenes.parse_scene(base_scene(outputs={"ftle": {"periods": 6, "n_phi": 8, "n_y": 4},
                                          "intensity": False}), "scene.toml")
    res = scenes.run_scene(s, tmp_path)
    assert written(res.directory) == {"ftle.npz", "ftle.png", "manifest.json"}
    z = np.load(res.directory / "ftle.npz")
    assert z["ftle"].shape == (4, 8) and np.isfinite(z["ftle"]).all()
    assert float(z["threshold"]) == pytest.approx(2 * np.log(6) / 6)
    m = json.loads((res.directory / "manifest.json").read_text())
    summ = m["steps"][0]["summary"]
    assert summ["regular_fraction"] == pytest.approx(np.mean(z["ftle"] < z["threshold"]))
    assert summ["ftle_max"] >= summ["ftle_mean"] > 0  # a mixing protocol stretches


def test_trajectories_every(tmp_path):
    raw = base_scene(tracers={"kind": "grid", "n": 4},
                outputs={"trajectories": {"every": 2, "periods": 5}})
    res = scenes.run_scene(scenes.parse_scene(raw, "s.toml"), tmp_path)
    t = np.load(res.directory / "trajectories.npz")
    assert t["periods"].tolist() == [0, 2, 4, 5]
    full = np.asarray(exact.trajectory(t["points"][0], Protocol(0.15, 0.15, np.deg2rad(45),
                                                                np.deg2rad(65)), 5))
    np.testing.assert_allclose(t["points"], full[[0, 2, 4, 5]], rtol=0, atol=1e-13)
