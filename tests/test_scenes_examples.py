"""Example scenes (`scenes/*.toml`) end to end: the paper's cases, small variants of every
example writing exactly the files they plan, the rigid-rotation and comparison scenes.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from scene_helpers import (
    PAPER,
    PAPER_CASES,
    SCENES,
    SMALL,
    SMALL_FOR,
    expected_files,
    in_half_ball,
    written,
)

from tumbler_ode import methods, scenes
from tumbler_ode.analysis import mixing
from tumbler_ode.core import exact, model
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators import rigid


def test_paper_scenes_are_the_papers_cases():
    got = set()
    for name in PAPER:
        s = scenes.load_scene(SCENES / f"{name}.toml")
        p = s["protocol"]
        got.add((p["theta_z_deg"], p["theta_x_deg"], s.tracers["rbar"], s.eps_z))
        assert s.eps_z == s.eps_x and s.periods == 200
        assert (s.tracers["N"], s.tracers["M"]) == (14, 10)
        assert set(s.outputs) == {"intensity", "pattern", "poincare"}
    assert got == PAPER_CASES


def test_every_example_scene_validates_and_plans():
    files = sorted(SCENES.glob("*.toml"))
    assert {f.stem for f in files} >= set(PAPER) | {"exact_vs_diffrax", "rigid_rotation",
                                                    "diffusion_fig2b", "peclet_sweep_fig2b",
                                                    "pwi_exceptional_set"}
    for f in files:
        s = scenes.load_scene(f)
        steps = scenes.plan_scene(s)
        assert [st.name for st in steps] == [k for k in scenes.OUTPUT_KINDS if k in s.outputs]
        text = scenes.format_plan(s, steps)
        assert s.name in text and "manifest.json" in text


@pytest.mark.parametrize("name", PAPER)
def test_paper_scene_small_variant_writes_exactly_its_outputs(name, tmp_path):
    s = scenes.load_scene(SCENES / f"{name}.toml", SMALL)
    res = scenes.run_scene(s, tmp_path)
    assert res.directory == tmp_path / name
    assert written(res.directory) == expected_files(scenes.plan_scene(s)) == set(res.files)
    m = json.loads((res.directory / "manifest.json").read_text())
    assert m["complete"] is True and m["integrator_used"] is False
    assert [st["name"] for st in m["steps"]] == ["intensity", "pattern", "poincare"]
    data = np.loadtxt(res.directory / "intensity.csv", delimiter=",", skiprows=1)
    assert data.shape == (4, 3)
    assert data[0, 1] == 1.0  # even N: the segregated initial condition has I(0) = 1
    # the scene's intensity curve is the library's (angles in degrees -> radians)
    p = Protocol.symmetric_deg(s.eps_z, s["protocol"]["theta_z_deg"],
                               s["protocol"]["theta_x_deg"])
    c = mixing.intensity_curve(s.tracers["rbar"], p, periods=3, N=4, M=2)
    np.testing.assert_array_equal(data[:, 1], c.I)
    np.testing.assert_array_equal(data[:, 2], c.left_out)
    it = np.load(res.directory / "poincare.npz")["iterates"]
    assert it.shape == (5, 3, 3)


def test_rigid_rotation_scene_matches_the_rigid_rotation(tmp_path):
    s = scenes.load_scene(SCENES / "rigid_rotation.toml", ["protocol.periods=4"])
    res = scenes.run_scene(s, tmp_path)
    assert written(res.directory) == expected_files(scenes.plan_scene(s))
    summary = json.loads((res.directory / "comparison.json").read_text())
    assert len(summary["period_max"]) == 4
    assert summary["max_error"] < 1e-12
    # the trajectories against an independent rigid rotation (scipy.spatial rotations):
    # clockwise about z by theta is a rotation by -theta about +z; about x, by +theta
    from scipy.spatial.transform import Rotation

    tz, tx = s.theta_z, s.theta_x
    R = Rotation.from_rotvec([tx, 0, 0]) * Rotation.from_rotvec([0, 0, -tz])
    t = np.load(res.directory / "trajectories.npz")
    p0 = t["points"][0]
    assert np.abs(p0[:, 1]).min() > 0 and (p0[:, 1] < 0).all()
    for n in range(5):
        ref = (R**n).apply(p0)
        assert np.max(np.abs(t["points"][n] - ref)) < 1e-12
    # material is carried above the free surface: a full-sphere check
    assert (t["points"][1:, :, 1] > 0).any()


def test_rigid_rotation_is_the_flow_of_the_bulk_field():
    p = np.random.default_rng(1).normal(size=(20, 3)) * 0.4
    for axis in ("z", "x"):
        h = 1e-6
        d = (rigid.rotate(p, axis, h) - rigid.rotate(p, axis, -h)) / (2 * h)
        v = np.asarray(model.velocity(p, axis, 0.3, layer=np.zeros(20, bool)))
        np.testing.assert_allclose(d, v, atol=1e-9)
    # scipy backend of the integrated solid-body rotation
    q = rigid.rotate_scipy(p, "x", 2.5, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(q, rigid.rotate(p, "x", 2.5), atol=1e-12)


def test_comparison_scene_small_variant_scipy(tmp_path):
    s = scenes.load_scene(SCENES / "exact_vs_diffrax.toml",
                          ["protocol.periods=1", "outputs.comparison.max_points=4",
                           "method.kind=scipy", "method.solver=DOP853", "method.events=true"])
    res = scenes.run_scene(s, tmp_path)
    assert written(res.directory) == expected_files(scenes.plan_scene(s))
    summary = json.loads((res.directory / "comparison.json").read_text())
    assert summary["points"] == 4
    assert max(summary["rotation_max"]) < 1e-9  # DOP853 at rtol 1e-12 with events
    assert summary["crossing_mismatch"] == [0, 0]


@pytest.mark.slow  # one diffrax compilation
def test_comparison_scene_small_variant_diffrax(tmp_path):
    s = scenes.load_scene(SCENES / "exact_vs_diffrax.toml",
                          ["protocol.periods=1", "outputs.comparison.max_points=3",
                           "method.solver=tsit5", "method.rtol=1e-10",
                           "outputs.comparison.plot=false"])
    res = scenes.run_scene(s, tmp_path)
    assert written(res.directory) == {"comparison.json", "comparison.txt", "manifest.json"}
    summary = json.loads((res.directory / "comparison.json").read_text())
    assert max(summary["rotation_max"]) < 1e-7
    assert summary["crossing_mismatch"] == [0, 0]
    m = json.loads((res.directory / "manifest.json").read_text())
    assert m["integrator_used"] and "diffrax" in m["versions"]


def _sde_library_curve(s, D):
    """The library's I(n) in the volume with diffusion, for the scene's tracers and SDE."""
    from tumbler_ode.analysis import volume

    m, tr = s.method, s.tracers
    return volume.intensity_curve_diffusion(scenes.scene_protocol(s), s.outputs[next(iter(
        s.outputs))]["periods"], D=D, where=s["effects"]["diffusion_where"], key=m["seed"],
        solver=m["solver"], dt=m["dt"], K=tr["K"], N=tr["N"], M=tr["M"], Mr=tr["Mr"])


def test_diffusion_scene_small_variant(tmp_path):
    """The SDE scene: I(n) in the volume is the library's `volume.intensity_curve_diffusion` for
    the scene's seed, solver and step (bit for bit), the trajectories are the same Brownian
    paths, every tracer stays in the half ball, and the manifest names diffrax."""
    from tumbler_ode.effects import diffusion

    s = scenes.load_scene(SCENES / "diffusion_fig2b.toml", SMALL_FOR["diffusion_fig2b"])
    m = scenes.scene_method(s)
    assert isinstance(m, methods.SDE) and (m.D, m.seed, m.dt, m.where) == (1e-3, 17, 0.05,
                                                                          "layer")
    res = scenes.run_scene(s, tmp_path)
    assert written(res.directory) == expected_files(scenes.plan_scene(s))
    data = np.loadtxt(res.directory / "intensity.csv", delimiter=",", skiprows=1)
    ref = _sde_library_curve(s, 1e-3)
    np.testing.assert_array_equal(data[:, 1], ref.I)
    np.testing.assert_array_equal(data[:, 2], ref.left_out)
    assert data[0, 1] == 1.0  # even N: gray x >= 0 fills half of the bins exactly
    t = np.load(res.directory / "trajectories.npz")
    assert t["periods"].tolist() == [0, 1, 2] and t["gray"].shape == (4,)
    np.testing.assert_array_equal(t["points"], ref.result.points)
    assert in_half_ball(t["points"]) and (ref.result.outside == 0).all()
    # Brownian motion moved the tracers off the deterministic map
    det = np.asarray(exact.trajectory(t["points"][0], scenes.scene_protocol(s), 2))
    assert np.abs(t["points"][1:] - det[1:]).max() > 1e-6
    man = json.loads((res.directory / "manifest.json").read_text())
    assert man["integrator_used"] and "diffrax" in man["versions"]
    assert man["scene"]["method"] == {"kind": "sde", "solver": "euler", "dt": 0.05, "seed": 17}
    assert diffusion.peclet(man["scene"]["effects"]["diffusion"]) == 1e3


def test_peclet_sweep_scene_small_variant(tmp_path):
    """One curve per Pe: each is the library's SDE curve at D = 1/Pe, the Pe = inf curve is
    the exact map's volume curve (`volume.intensity_curve_volume`) on the same tracers, all
    start at I(0) = 1, and peclet.csv holds their fits."""
    from tumbler_ode.analysis import volume

    s = scenes.load_scene(SCENES / "peclet_sweep_fig2b.toml", SMALL_FOR["peclet_sweep_fig2b"])
    (step,) = scenes.plan_scene(s)
    assert step.integrator and step.maps == 2 * 4 * 2 * 3
    res = scenes.run_scene(s, tmp_path)
    assert written(res.directory) == {"peclet.csv", "peclet_curves.csv", "peclet.png",
                                       "manifest.json"}
    curves = np.loadtxt(res.directory / "peclet_curves.csv", delimiter=",", skiprows=1)
    head = (res.directory / "peclet_curves.csv").read_text().splitlines()[0]
    assert head == "n,I_Pe100,I_Pe1000,I_Peinf"
    for j, pe in ((1, 1e2), (2, 1e3)):
        np.testing.assert_array_equal(curves[:, j], _sde_library_curve(s, 1.0 / pe).I)
    v = volume.intensity_curve_volume(scenes.scene_protocol(s), 2, 1, 2, 1, 1)
    np.testing.assert_array_equal(curves[:, 3], v.I[0])
    assert (curves[0, 1:] == 1.0).all()
    rows = list(csv.DictReader((res.directory / "peclet.csv").open()))
    assert [float(r["Pe"]) for r in rows] == [1e2, 1e3, np.inf]
    for r, j in zip(rows, (1, 2, 3), strict=True):
        f = mixing.fit_tau_bias(curves[:, j])
        assert float(r["bias"]) == pytest.approx(f.bias, rel=1e-9, abs=1e-12)
        assert float(r["D"]) == (0.0 if j == 3 else 1.0 / float(r["Pe"]))


def test_pwi_scene_small_variant(tmp_path):
    """The cut-and-shuffle scene: the trajectories are the PWI's (an isometry of each shell:
    |p| kept to rounding), the coverage is `pwi.coverage`'s and grows with N and d."""
    from tumbler_ode.integrators import pwi

    s = scenes.load_scene(SCENES / "pwi_exceptional_set.toml", SMALL_FOR["pwi_exceptional_set"])
    assert isinstance(scenes.scene_method(s), methods.PWI) and s.eps_z is None
    res = scenes.run_scene(s, tmp_path)
    assert written(res.directory) == expected_files(scenes.plan_scene(s))
    t = np.load(res.directory / "trajectories.npz")
    pr = scenes.scene_protocol(s)
    np.testing.assert_array_equal(t["points"], pwi.trajectory(t["points"][0], pr, 3)[[0, 3]])
    r = np.linalg.norm(t["points"], axis=-1)
    assert np.abs(r - r[0]).max() < 1e-15 and (t["points"][..., 1] <= 0).all()
    e = json.loads((res.directory / "exceptional_set.json").read_text())
    c = pwi.coverage(pr, [1, 2], [0.05, 0.1], samples=200)
    np.testing.assert_array_equal(e["phi"], c.phi)
    phi = np.asarray(e["phi"])
    assert (np.diff(phi, axis=0) >= 0).all() and (np.diff(phi, axis=1) >= 0).all()
    assert 0 < phi[0, 0] < 1
    np.testing.assert_allclose(e["line_density"], phi / np.asarray([0.05, 0.1]), rtol=1e-15)
    rows = np.loadtxt(res.directory / "exceptional_set.csv", delimiter=",", skiprows=1)
    assert rows.shape == (4, 5)
    np.testing.assert_array_equal(rows[:, 2], phi.ravel())
