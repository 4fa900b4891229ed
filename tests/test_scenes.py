"""Scenes (`tumbler_ode.scenes`, `tumbler-ode run`): validation, planning, outputs.

Every example scene runs in a small variant and writes exactly the files it asks for; the
planner's promises are checked with spies (an exact-only scene never touches an integrator,
an intensity-only scene never materialises a trajectory, a Poincare section advects only its
seeds); malformed scenes give one-line errors naming the key; the rigid-rotation sanity scene
matches the rigid rotation to 1e-12.
"""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from tumbler_ode import cli, methods, scenes
from tumbler_ode.analysis import mixing
from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.integrators import rigid

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
PAPER = ["fig2a", "fig2b", "fig4a", "fig4b", "fig5a", "fig5b", "fig6a", "fig6b"]
#: The paper's eight example cases (theta_z deg, theta_x deg, Rbar, eps): MODEL.md.
PAPER_CASES = {(30, 5, 0.9, 0.15), (45, 65, 0.5, 0.15), (180, 180, 0.62, 0.15),
               (355, 180, 0.88, 0.15), (30, 180, 0.71, 0.05), (305, 55, 0.23, 0.05),
               (85, 85, 0.4, 0.05), (355, 205, 0.88, 0.05)}
#: Small variant of a paper scene for CI.
SMALL = ["protocol.periods=3", "tracers.N=4", "tracers.M=2", "outputs.pattern.M=2",
         "outputs.poincare.periods=4", "outputs.poincare.seeds=3", "outputs.pattern.periods=2"]


#: Small variants of the issue-17 scenes (diffusion, Péclet sweep, PWI): 4 volume tracers,
#: 2 periods, Euler-Maruyama at dt = 0.05 (the cheapest compilation; one SDE compilation is
#: shared by the SDE tests of a session).
SDE_SMALL = ["protocol.periods=2", "tracers.K=1", "tracers.N=2", "tracers.M=1",
             "tracers.Mr=1", "method.dt=0.05", "method.solver=euler"]
SMALL_FOR = {
    "diffusion_fig2b": SDE_SMALL + ["outputs.trajectories.every=1"],
    "peclet_sweep_fig2b": SDE_SMALL + ["outputs.peclet.pe=[1e2, 1e3]"],
    "peclet_band_islands": ["protocol.periods=2", "tracers.N=2", "tracers.M=2",
                            "outputs.peclet.pe=[1e2]"],
    "peclet_band_fig2b": ["protocol.periods=2", "tracers.N=2", "tracers.M=2",
                          "outputs.peclet.pe=[1e2]"],
    "pwi_exceptional_set": ["protocol.periods=3", "tracers.n=2",
                            "outputs.exceptional_set.samples=200",
                            "outputs.exceptional_set.periods=[1, 2]",
                            "outputs.exceptional_set.thickness=[0.05, 0.1]"],
    "fig2b": SMALL,
    "rigid_rotation": ["protocol.periods=1"],
    "exact_vs_diffrax": ["protocol.periods=1", "outputs.comparison.max_points=3",
                         "outputs.comparison.plot=false"],
}


def _written(run_dir: Path) -> set[str]:
    return {p.name for p in run_dir.iterdir()}


def _expected(steps) -> set[str]:
    return {f for st in steps for f in st.files} | {"manifest.json"}


def _base(**over) -> dict:
    """A valid raw scene (as read from TOML), with table overrides."""
    raw = {
        "tumbler": {"eps": 0.15},
        "protocol": {"theta_z_deg": 45.0, "theta_x_deg": 65.0, "periods": 3},
        "tracers": {"kind": "shell", "rbar": 0.5, "N": 4, "M": 2},
        "outputs": {"intensity": {"plot": False}},
    }
    for k, v in over.items():
        if v is None:
            raw.pop(k, None)
        else:
            raw[k] = v
    return raw


# --------------------------------------------------------------------------------------
# Example scenes
# --------------------------------------------------------------------------------------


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
    assert _written(res.directory) == _expected(scenes.plan_scene(s)) == set(res.files)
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
    assert _written(res.directory) == _expected(scenes.plan_scene(s))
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
    assert _written(res.directory) == _expected(scenes.plan_scene(s))
    summary = json.loads((res.directory / "comparison.json").read_text())
    assert summary["points"] == 4
    assert max(summary["rotation_max"]) < 1e-9  # DOP853 at rtol 1e-12 with events
    assert summary["crossing_mismatch"] == [0, 0]


@pytest.mark.slow  # one diffrax compilation (~15-25 s)
def test_comparison_scene_small_variant_diffrax(tmp_path):
    s = scenes.load_scene(SCENES / "exact_vs_diffrax.toml",
                          ["protocol.periods=1", "outputs.comparison.max_points=3",
                           "method.solver=tsit5", "method.rtol=1e-10",
                           "outputs.comparison.plot=false"])
    res = scenes.run_scene(s, tmp_path)
    assert _written(res.directory) == {"comparison.json", "comparison.txt", "manifest.json"}
    summary = json.loads((res.directory / "comparison.json").read_text())
    assert max(summary["rotation_max"]) < 1e-7
    assert summary["crossing_mismatch"] == [0, 0]
    m = json.loads((res.directory / "manifest.json").read_text())
    assert m["integrator_used"] and "diffrax" in m["versions"]


# --------------------------------------------------------------------------------------
# Diffusion (SDE), the Péclet sweep, the zero-thickness limit (PWI)
# --------------------------------------------------------------------------------------


def _sde_library_curve(s, D):
    """The library's I(n) in the volume with diffusion, for the scene's tracers and SDE."""
    from tumbler_ode.effects import diffusion

    m, tr = s.method, s.tracers
    return diffusion.intensity_curve(scenes.scene_protocol(s), s.outputs[next(iter(
        s.outputs))]["periods"], D=D, where=s["effects"]["diffusion_where"], key=m["seed"],
        solver=m["solver"], dt=m["dt"], K=tr["K"], N=tr["N"], M=tr["M"], Mr=tr["Mr"])


def _in_half_ball(p):
    return (np.linalg.norm(p, axis=-1) <= 1.0 + 1e-12).all() and (p[..., 1] <= 0.0).all()


def test_diffusion_scene_small_variant(tmp_path):
    """The SDE scene: I(n) in the volume is the library's `diffusion.intensity_curve` for
    the scene's seed, solver and step (bit for bit), the trajectories are the same Brownian
    paths, every tracer stays in the half ball, and the manifest names diffrax."""
    from tumbler_ode.effects import diffusion

    s = scenes.load_scene(SCENES / "diffusion_fig2b.toml", SMALL_FOR["diffusion_fig2b"])
    m = scenes.scene_method(s)
    assert isinstance(m, methods.SDE) and (m.D, m.seed, m.dt, m.where) == (1e-3, 17, 0.05,
                                                                          "layer")
    res = scenes.run_scene(s, tmp_path)
    assert _written(res.directory) == _expected(scenes.plan_scene(s))
    data = np.loadtxt(res.directory / "intensity.csv", delimiter=",", skiprows=1)
    ref = _sde_library_curve(s, 1e-3)
    np.testing.assert_array_equal(data[:, 1], ref.I)
    np.testing.assert_array_equal(data[:, 2], ref.left_out)
    assert data[0, 1] == 1.0  # even N: gray x >= 0 fills half of the bins exactly
    t = np.load(res.directory / "trajectories.npz")
    assert t["periods"].tolist() == [0, 1, 2] and t["gray"].shape == (4,)
    np.testing.assert_array_equal(t["points"], ref.result.points)
    assert _in_half_ball(t["points"]) and (ref.result.outside == 0).all()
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
    assert _written(res.directory) == {"peclet.csv", "peclet_curves.csv", "peclet.png",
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
    assert _written(res.directory) == _expected(scenes.plan_scene(s))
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


def test_diffusion_scene_plans_the_sde():
    s = scenes.load_scene(SCENES / "diffusion_fig2b.toml", SDE_SMALL)
    assert isinstance(scenes.scene_method(s), methods.SDE)
    steps = scenes.plan_scene(s)
    assert all(st.integrator for st in steps)
    assert "trajectory" in steps[0].stores and steps[0].points == 4
    assert "Pe = 1000" in scenes.format_plan(s, steps)


@pytest.mark.slow  # a second SDE compilation (period_map, one period)
def test_sde_engine_streamed_period_by_period_is_one_call():
    """`_Engine.advance` passes the periods done as `first_period`: streaming the SDE
    period by period draws exactly the Brownian paths of one trajectory call."""
    s = scenes.load_scene(SCENES / "diffusion_fig2b.toml", SMALL_FOR["diffusion_fig2b"])
    eng = scenes._Engine(s)
    p0, _ = scenes._tracer_points(s)
    q = p0
    for n in range(2):
        q = eng.advance(q, 1, first_period=n)
    _, traj = eng.trajectory(p0, 2)
    np.testing.assert_array_equal(q, traj[-1])
    assert eng.maps == 2 * 2 * 4 * 2


@pytest.mark.slow  # two SDE compilations (one per axis)
def test_sde_method_rotate_is_one_rotation_of_the_sde():
    """`SDE.rotate` is the SDE over one rotation (a period whose other angle is 0), its path
    picked by `index`; with small D it stays near the exact rotation (heun, dt 0.05)."""
    from tumbler_ode.effects import diffusion

    p = np.array([[0.3, -0.5, 0.2], [-0.1, -0.05, 0.6], [0.0, -0.9, 0.1], [0.0, -1.0, 0.0]])
    m = methods.SDE(D=1e-6, dt=0.05, seed=5)
    for axis, pr in (("z", Protocol(0.15, 0.15, 1.0, 0.0)),
                     ("x", Protocol(0.15, 0.15, 0.0, 1.0, "xz"))):
        r = m.rotate(p, axis, 0.15, 1.0)
        ref = diffusion.period_map(p, pr, 1, D=1e-6, key=5, dt=0.05).points
        np.testing.assert_array_equal(r.points, ref)
        assert r.success.all() and _in_half_ball(r.points)
        assert np.abs(r.points - np.asarray(exact.rotate(p, axis, 0.15, 1.0))).max() < 0.02
        assert not np.array_equal(m.rotate(p, axis, 0.15, 1.0, index=1).points, r.points)


# --------------------------------------------------------------------------------------
# The planner computes only what is needed (spies)
# --------------------------------------------------------------------------------------


def _forbid(monkeypatch, module, names):
    for n in names:
        def boom(*a, _n=n, **k):
            raise AssertionError(f"{module.__name__}.{_n} must not be called")
        monkeypatch.setattr(module, n, boom)


def _forbid_integrators(monkeypatch):
    from tumbler_ode.integrators import diffrax_ivp as integrate
    from tumbler_ode.integrators import scipy_ivp as reference

    _forbid(monkeypatch, integrate, ["rotate", "rotate_with_stats", "period_map",
                                     "period_map_with_stats"])
    _forbid(monkeypatch, reference, ["rotate", "rotate_with_stats", "period_map",
                                     "period_map_with_stats"])
    _forbid(monkeypatch, rigid, ["rotate_diffrax", "rotate_scipy"])
    return integrate.compile_count()


def test_exact_only_scene_never_calls_an_integrator(monkeypatch, tmp_path):
    from tumbler_ode.integrators import diffrax_ivp as integrate

    before = _forbid_integrators(monkeypatch)
    s = scenes.load_scene(SCENES / "fig2b.toml", SMALL)
    steps = scenes.plan_scene(s)
    assert not any(st.integrator for st in steps)
    scenes.run_scene(s, tmp_path)
    assert integrate.compile_count() == before


def _spy_sde_machinery(monkeypatch):
    """Count the diffrax SDE pieces built (Brownian trees, paths, control terms; the
    diffusion module looks them up on `diffrax` at call time) and forbid the SDE entry
    points of `effects.diffusion` (a compiled SDE run would not rebuild them)."""
    import diffrax

    from tumbler_ode.effects import diffusion

    built = []
    for n in ("VirtualBrownianTree", "UnsafeBrownianPath", "ControlTerm"):
        real = getattr(diffrax, n)
        monkeypatch.setattr(diffrax, n, lambda *a, _r=real, _n=n, **k: built.append(_n)
                            or _r(*a, **k))
    _forbid(monkeypatch, diffusion, ["period_map", "trajectory", "diffuse", "intensity_curve",
                                     "intensity_from_trajectory", "_integrate", "_run"])
    return built


@pytest.mark.parametrize("name", ["fig2b", "rigid_rotation", "pwi_exceptional_set"])
def test_deterministic_scenes_never_build_sde_machinery(name, monkeypatch, tmp_path):
    built = _spy_sde_machinery(monkeypatch)
    s = scenes.load_scene(SCENES / f"{name}.toml", SMALL_FOR[name])
    assert not isinstance(scenes.scene_method(s), methods.SDE)
    scenes.run_scene(s, tmp_path)
    assert built == []


@pytest.mark.slow  # one diffrax compilation
def test_diffrax_scene_never_builds_sde_machinery(monkeypatch, tmp_path):
    built = _spy_sde_machinery(monkeypatch)
    s = scenes.load_scene(SCENES / "exact_vs_diffrax.toml", SMALL_FOR["exact_vs_diffrax"])
    scenes.run_scene(s, tmp_path)
    assert built == []


@pytest.mark.slow  # a fresh interpreter compiles the exact kernels again (~15 s)
def test_deterministic_scenes_never_import_the_diffusion_module(tmp_path):
    """In a fresh interpreter, an exact scene and a PWI scene run end to end without
    importing `tumbler_ode.effects.diffusion` (its imports in the scene package are lazy)."""
    code = (
        "import sys\n"
        "from tumbler_ode import scenes\n"
        f"for name, small in {[(n, SMALL_FOR[n]) for n in ('fig2b', 'pwi_exceptional_set')]!r}:\n"
        f"    s = scenes.load_scene({str(SCENES)!r} + '/' + name + '.toml', small)\n"
        f"    scenes.run_scene(s, {str(tmp_path)!r})\n"
        "print('tumbler_ode.effects.diffusion' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    assert out.stdout.strip() == "False", out.stderr
    assert {p.name for p in tmp_path.iterdir()} == {"fig2b", "pwi_exceptional_set"}


def test_pwi_scene_never_builds_an_integrator(monkeypatch, tmp_path):
    from tumbler_ode.integrators import diffrax_ivp as integrate

    before = _forbid_integrators(monkeypatch)
    built = _spy_sde_machinery(monkeypatch)
    s = scenes.load_scene(SCENES / "pwi_exceptional_set.toml", SMALL_FOR["pwi_exceptional_set"])
    steps = scenes.plan_scene(s)
    assert not any(st.integrator for st in steps)
    assert "no integrator is built" in scenes.format_plan(s, steps)
    scenes.run_scene(s, tmp_path)
    assert integrate.compile_count() == before and built == []


def test_intensity_only_scene_streams_and_stores_no_trajectory(monkeypatch, tmp_path):
    calls = []
    real = mixing.intensity_curve
    monkeypatch.setattr(mixing, "intensity_curve", lambda *a, **k: calls.append(k) or real(*a, **k))
    _forbid(monkeypatch, exact, ["trajectory"])
    _forbid(monkeypatch, scenes._Engine, ["trajectory"])
    _forbid_integrators(monkeypatch)
    s = scenes.parse_scene(_base(), "scene.toml")
    res = scenes.run_scene(s, tmp_path)
    assert calls == [dict(N=4, M=2)]
    assert _written(res.directory) == {"intensity.csv", "intensity_fit.json", "manifest.json"}
    assert "no trajectory" in scenes.plan_scene(s)[0].stores


def test_intensity_x_first_runs_the_one_kernel(monkeypatch, tmp_path):
    """x-rotation first: the protocol's order goes into the one compiled kernel (no
    period-by-period engine), and I(n) matches an explicit composition of exact rotations
    (x, then z)."""
    _forbid(monkeypatch, scenes._Engine, ["advance"])
    _forbid(monkeypatch, exact, ["trajectory"])
    s = scenes.parse_scene(_base(protocol={"theta_z_deg": 45.0, "theta_x_deg": 65.0,
                                           "periods": 3, "order": "xz"}), "scene.toml")
    res = scenes.run_scene(s, tmp_path)
    I = np.loadtxt(res.directory / "intensity.csv", delimiter=",", skiprows=1)[:, 1]
    from tumbler_ode.core import shells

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
    _forbid(monkeypatch, exact, ["period_map"])
    _forbid(monkeypatch, mixing, ["intensity_curve", "intensity_curve_batch"])
    _forbid_integrators(monkeypatch)
    s = scenes.parse_scene(_base(outputs={"poincare": {"seeds": 5, "periods": 7}}), "scene.toml")
    (step,) = scenes.plan_scene(s)
    assert (step.points, step.periods, step.maps) == (5, 7, 70)
    res = scenes.run_scene(s, tmp_path)
    assert shapes == [(5, 3)]
    assert _written(res.directory) == {"poincare.npz", "poincare.png", "manifest.json"}


def test_pattern_keeps_only_final_positions(monkeypatch, tmp_path):
    shapes = []
    real = exact.period_map
    monkeypatch.setattr(exact, "period_map",
                        lambda p, *a, **k: shapes.append((np.shape(p), a[-1])) or real(p, *a, **k))
    _forbid(monkeypatch, exact, ["trajectory"])
    s = scenes.parse_scene(_base(outputs={"pattern": {"M": 3, "periods": 4,
                                                      "save_points": True}}), "scene.toml")
    res = scenes.run_scene(s, tmp_path)
    assert shapes == [((4 * 4 * 9, 3), 4)]
    z = np.load(res.directory / "pattern.npz")
    assert z["points"].shape == (144, 3)


def test_ftle_output(tmp_path, monkeypatch):
    _forbid_integrators(monkeypatch)
    s = scenes.parse_scene(_base(outputs={"ftle": {"periods": 6, "n_phi": 8, "n_y": 4},
                                          "intensity": False}), "scene.toml")
    res = scenes.run_scene(s, tmp_path)
    assert _written(res.directory) == {"ftle.npz", "ftle.png", "manifest.json"}
    z = np.load(res.directory / "ftle.npz")
    assert z["ftle"].shape == (4, 8) and np.isfinite(z["ftle"]).all()
    assert float(z["threshold"]) == pytest.approx(2 * np.log(6) / 6)
    m = json.loads((res.directory / "manifest.json").read_text())
    summ = m["steps"][0]["summary"]
    assert summ["regular_fraction"] == pytest.approx(np.mean(z["ftle"] < z["threshold"]))
    assert summ["ftle_max"] >= summ["ftle_mean"] > 0  # a mixing protocol stretches


def test_order_xz_is_x_first(tmp_path):
    pts = [[0.3, -0.5, 0.2], [-0.1, -0.05, 0.6], [0.0, -0.9, 0.1]]
    raw = _base(tumbler={"eps_z": 0.15, "eps_x": 0.3},
                effects={"layer_depths": "independent"},
                protocol={"theta_z_deg": 40.0, "theta_x_deg": 100.0, "periods": 3,
                          "order": "xz"},
                tracers={"kind": "points", "points": pts},
                outputs={"trajectories": {}})
    res = scenes.run_scene(scenes.parse_scene(raw, "s.toml"), tmp_path)
    t = np.load(res.directory / "trajectories.npz")["points"]
    p = np.asarray(pts)
    tz, tx = np.deg2rad(40.0), np.deg2rad(100.0)
    for n in range(1, 4):
        p = np.asarray(exact.rotate(exact.rotate(p, "x", 0.3, tx), "z", 0.15, tz))
        np.testing.assert_allclose(t[n], p, rtol=0, atol=1e-13)


def test_trajectories_every(tmp_path):
    raw = _base(tracers={"kind": "grid", "n": 4},
                outputs={"trajectories": {"every": 2, "periods": 5}})
    res = scenes.run_scene(scenes.parse_scene(raw, "s.toml"), tmp_path)
    t = np.load(res.directory / "trajectories.npz")
    assert t["periods"].tolist() == [0, 2, 4, 5]
    full = np.asarray(exact.trajectory(t["points"][0], Protocol(0.15, 0.15, np.deg2rad(45),
                                                                np.deg2rad(65)), 5))
    np.testing.assert_allclose(t["points"], full[[0, 2, 4, 5]], rtol=0, atol=1e-13)


# --------------------------------------------------------------------------------------
# Malformed scenes
# --------------------------------------------------------------------------------------

MALFORMED = [
    # (raw-scene edit, the key named, part of the problem)
    (dict(protocol={"theta_z": 45, "theta_x_deg": 65}), "[protocol] theta_z:",
     "did you mean 'theta_z_deg'"),
    (dict(protocol={"theta_z_deg": "abc", "theta_x_deg": 65}), "[protocol] theta_z_deg:",
     "expected a number, got 'abc'"),
    (dict(protocol={"theta_z_deg": 45, "theta_x_deg": -5}), "[protocol] theta_x_deg:",
     "must be >= 0"),
    (dict(protocol={"theta_z_deg": 45}), "[protocol] theta_x_deg:", "missing"),
    (dict(protocol={"theta_z_deg": 45, "theta_x_deg": 65, "periods": 2.5}),
     "[protocol] periods:", "whole number"),
    (dict(protocol={"theta_z_deg": 45, "theta_x_deg": 65, "order": "yz"}),
     "[protocol] order:", "expected one of ['zx', 'xz']"),
    (dict(tumbler={"eps": 1.5}), "[tumbler] eps:", "must be < 1"),
    (dict(tumbler={"eps_z": 0.15, "eps_x": 0.05}), "[tumbler] eps_x:",
     "needs eps_z == eps_x"),
    (dict(tumbler={"eps_z": 0.15, "eps_x": 0.05}, effects={"layer_depths": "independent"}),
     "[tracers] kind:", "invariant shells exist only for symmetric layer depths"),
    (dict(tumbler=None), "[tumbler] eps:", "missing"),
    (dict(tracer={"kind": "shell"}), "[tracer]:", "did you mean 'tracers'"),
    (dict(tracers={"kind": "shell", "rbar": 0.1}), "[tracers] rbar:", "(eps, 1)"),
    (dict(tracers={"kind": "points", "points": [[0, 0.5, 0]]}), "[tracers] points:",
     "above the free surface"),
    (dict(tracers={"kind": "points", "points": [[0, -0.5, 0]], "M": 3}), "[tracers] M:",
     "only used with kind = 'shell'"),
    (dict(tracers={"kind": "grid", "n": 4}), "[outputs.intensity]:",
     "needs shell tracers ([tracers] kind = 'shell') or volume tracers"),
    (dict(tracers={"kind": "points", "points": [[0, -0.5, 0]]}, outputs={"ftle": {}}),
     "[outputs.ftle]:", "needs shell tracers"),
    (dict(effects={"flowing_layer": "yes"}), "[effects] flowing_layer:",
     "expected true or false"),
    (dict(effects={"flowing_layer": False}), "[tracers] kind:", "needs the flowing layer"),
    (dict(method={"kind": "difrax"}), "[method] kind:", "did you mean 'diffrax'"),
    (dict(method={"solver": "dopri8"}), "[method] solver:", "only used with kind"),
    (dict(method={"kind": "scipy", "events": False}), "[method] events:",
     "always locates the crossings"),
    (dict(method={"kind": "scipy", "solver": "dop853"}), "[method] solver:",
     "did you mean 'DOP853'"),
    (dict(method={"kind": "diffrax", "solver": "euler"}), "[method] dt:", "fixed step"),
    (dict(method={"kind": "diffrax", "rtol": 0.0}), "[method] rtol:", "must be >="),
    (dict(outputs={"intensty": {}}), "[outputs.intensty]:", "did you mean 'intensity'"),
    (dict(outputs={}), "[outputs]:", "no output requested"),
    (dict(outputs={"comparison": {}}), "[outputs.comparison]:", "set [method] kind"),
    (dict(outputs={"intensity": {"fit": 1}}), "[outputs.intensity] fit:", "true or false"),
    (dict(outputs={"pattern": {"formats": ["jpg"]}}), "[outputs.pattern] formats:",
     "unknown image format 'jpg'"),
    (dict(outputs={"comparison": {"periods": 0}}, method={"kind": "scipy"}),
     "[outputs.comparison] periods:", "must be >= 1"),
    (dict(naem="x"), "naem:", "did you mean 'name'"),
    # diffusion, the Péclet sweep, the PWI (issue 17)
    (dict(effects={"diffusion": 1e-3}), "[effects] diffusion:", "needs [method] kind = 'sde'"),
    (dict(effects={"diffusion": -1.0}), "[effects] diffusion:", "must be >= 0"),
    (dict(effects={"diffusion_where": "bulk"}), "[effects] diffusion_where:",
     "expected one of ['layer', 'everywhere']"),
    (dict(method={"kind": "sde"}, effects={"diffusion": 1e-3}, outputs={"poincare": {}}),
     "[outputs.poincare]:", "diffusing seeds leave the shell"),
    (dict(tracers={"kind": "shell", "rbar": 0.5, "band_width": 1.0}), "[tracers] band_width:",
     "must be < 1"),
    (dict(tracers={"kind": "shell", "rbar": 0.5, "band_width": 0.0}), "[tracers] band_width:",
     "must be > 0"),
    (dict(tracers={"kind": "volume", "band_width": 0.1}), "[tracers] band_width:",
     "only used with kind = 'shell'"),
    (dict(method={"kind": "sde"}, tracers={"kind": "volume"}), "[method] kind:",
     "needs [effects] diffusion > 0 or an [outputs.peclet] sweep"),
    (dict(method={"kind": "sde", "rtol": 1e-8}, effects={"diffusion": 1e-3},
          tracers={"kind": "volume"}), "[method] rtol:", "not an option of kind = 'sde'"),
    (dict(method={"kind": "sde", "solver": "hune"}, effects={"diffusion": 1e-3},
          tracers={"kind": "volume"}), "[method] solver:", "did you mean 'heun'"),
    (dict(method={"kind": "sde", "dt": 0.8}, effects={"diffusion": 1e-3},
          tracers={"kind": "volume"}), "[method] dt:", "must be <= 0.5"),
    (dict(method={"kind": "sde"}, effects={"diffusion": 1e-3, "flowing_layer": False},
          tracers={"kind": "volume"}), "[effects] flowing_layer:", "needs the flowing layer"),
    (dict(method={"seed": 3}), "[method] seed:", "only used with kind = 'sde'"),
    (dict(tracers={"kind": "volume"}, outputs={"peclet": {"pe": [1e3]}}), "[outputs.peclet]:",
     "needs [method] kind = 'sde'"),
    (dict(method={"kind": "sde"}, tracers={"kind": "grid"},
          outputs={"peclet": {"pe": [1e3]}}), "[outputs.peclet]:", "needs volume tracers"),
    (dict(method={"kind": "sde"}, tracers={"kind": "volume"},
          outputs={"peclet": {"pe": [1e3, 0]}}), "[outputs.peclet] pe:",
     "every value must be > 0"),
    (dict(method={"kind": "sde"}, tracers={"kind": "volume"},
          outputs={"peclet": {"pe": 1e3}}), "[outputs.peclet] pe:",
     "expected a non-empty list of finite numbers"),
    (dict(method={"kind": "sde"}, tracers={"kind": "volume"},
          outputs={"peclet": {}}), "[outputs.peclet] pe:", "missing (required)"),
    (dict(tracers={"kind": "volume"}, outputs={"pattern": {}}), "[outputs.pattern]:",
     "not available with [tracers] kind = 'volume'"),
    (dict(tracers={"kind": "volume", "rbar": 0.5}), "[tracers] rbar:",
     "only used with kind = 'shell'"),
    (dict(method={"kind": "pwi"}), "[tumbler] eps:", "takes no layer depth"),
    (dict(method={"kind": "pwi"}, tumbler=None), "[tracers] kind:",
     "'shell' tracers are defined by the layer depth"),
    (dict(method={"kind": "pwi"}, tumbler=None, tracers={"kind": "grid", "n": 2}),
     "[outputs.intensity]:", "not available with [method] kind = 'pwi'"),
    (dict(method={"kind": "pwi", "solver": "tsit5"}, tumbler=None,
          tracers={"kind": "grid", "n": 2}, outputs={"trajectories": {}}),
     "[method] solver:", "only used with kind"),
    (dict(outputs={"exceptional_set": {}}), "[outputs.exceptional_set]:",
     "needs [method] kind = 'pwi'"),
    (dict(method={"kind": "pwi"}, tumbler=None, tracers={"kind": "grid", "n": 2},
          outputs={"exceptional_set": {"periods": [1, 2.5]}}),
     "[outputs.exceptional_set] periods:", "whole numbers >= 1"),
    (dict(method={"kind": "pwi"}, tumbler=None, tracers={"kind": "grid", "n": 2},
          outputs={"exceptional_set": {"thickness": [0.01, -0.1]}}),
     "[outputs.exceptional_set] thickness:", "every value must be > 0"),
    # periodic orbits, continuation, manifolds (issue 18)
    (dict(tracers={"kind": "grid", "n": 4}, outputs={"orbits": {}}), "[outputs.orbits]:",
     "needs shell tracers"),
    (dict(method={"kind": "scipy"}, outputs={"orbits": {}}), "[outputs.orbits]:",
     "needs [method] kind = 'exact'"),
    (dict(method={"kind": "diffrax"}, outputs={"manifolds": {}}), "[outputs.manifolds]:",
     "needs [method] kind = 'exact'"),
    (dict(tumbler={"eps_z": 0.15, "eps_x": 0.05}, effects={"layer_depths": "independent"},
          outputs={"manifolds": {}}), "[tracers] kind:",
     "invariant shells exist only for symmetric layer depths"),
    (dict(tracers={"kind": "points", "points": [[0, -0.5, 0]]},
          outputs={"branch": {"stop": 0.4}}), "[outputs.branch]:", "needs shell tracers"),
    (dict(outputs={"orbits": {"max_period": 0}}), "[outputs.orbits] max_period:",
     "must be >= 1"),
    (dict(outputs={"orbits": {"background": "bins"}}), "[outputs.orbits] background:",
     "expected one of ['poincare', 'none']"),
    (dict(outputs={"branch": {}}), "[outputs.branch] stop:", "missing (required)"),
    (dict(outputs={"branch": {"stop": 1.2}}), "[outputs.branch] stop:",
     "must lie in (eps, 1) = (0.15, 1)"),
    (dict(outputs={"branch": {"parameter": "eps", "stop": 0.6}}), "[outputs.branch] stop:",
     "must lie in (0, rbar) = (0, 0.5)"),
    (dict(outputs={"branch": {"parameter": "theta_z", "stop": 50}}),
     "[outputs.branch] parameter:", "did you mean 'theta_z_deg'"),
    (dict(outputs={"branch": {"parameter": "theta_x_deg", "stop": -5}}),
     "[outputs.branch] stop:", "must lie in [0,"),
    (dict(outputs={"branch": {"parameter": "theta_z_deg", "stop": 45}}),
     "[outputs.branch] stop:", "equals the start value 45.0"),
    (dict(outputs={"branch": {"stop": 0.4, "kind": "stable"}}), "[outputs.branch] kind:",
     "expected one of ['elliptic', 'hyperbolic', 'any']"),
    (dict(outputs={"branch": {"stop": 0.4, "step": 0}}), "[outputs.branch] step:",
     "must be > 0"),
    (dict(outputs={"manifolds": {"arclength": 0}}), "[outputs.manifolds] arclength:",
     "must be > 0"),
    (dict(outputs={"manifolds": {"index": -1}}), "[outputs.manifolds] index:", "must be >= 0"),
    (dict(outputs={"manifolds": {"periods": 3}}), "[outputs.manifolds] periods:",
     "unknown key; did you mean 'period'"),
]


@pytest.mark.parametrize("edit,key,problem", MALFORMED, ids=[m[1] for m in MALFORMED])
def test_malformed_scene_one_line_error_naming_the_key(edit, key, problem):
    with pytest.raises(scenes.SceneError) as e:
        scenes.parse_scene(_base(**edit), source="scene.toml")
    msg = str(e.value)
    assert isinstance(e.value, ValueError)
    assert "\n" not in msg
    assert msg.startswith(f"scene.toml: {key}"), msg
    assert problem in msg, msg


def _toml(d: dict, prefix="") -> str:
    """A tiny TOML writer for the test scenes (tables, numbers, strings, bools, lists)."""
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines = [f"{k} = {val(v)}" for k, v in d.items() if not isinstance(v, dict)]
    for k, v in d.items():
        if isinstance(v, dict):
            name = f"{prefix}{k}"
            if any(not isinstance(x, dict) for x in v.values()) or not v:
                lines.append(f"[{name}]")
            lines.append(_toml(v, name + "."))
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("edit,key,problem", MALFORMED[::3], ids=[m[1] for m in MALFORMED[::3]])
def test_cli_malformed_scene_exit_2_one_line_no_output(edit, key, problem, tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(_toml(_base(**edit)))
    assert tomllib.loads(f.read_text()) == json.loads(json.dumps(_base(**edit)))
    out = tmp_path / "out"
    rc = cli.main(["run", str(f), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"tumbler-ode: error: bad.toml: {key}"), err
    assert not out.exists()


def test_cli_invalid_toml_and_bad_set(tmp_path, capsys):
    f = tmp_path / "broken.toml"
    f.write_text("[protocol]\ntheta_z_deg = = 3\n")
    assert cli.main(["run", str(f), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tumbler-ode: error: broken.toml: invalid TOML") and err.count("\n") == 1
    assert cli.main(["run", str(SCENES / "fig2b.toml"), "--set", "protocol.periods"]) == 2
    assert "expected 'table.key=value'" in capsys.readouterr().err
    assert cli.main(["run", str(SCENES / "fig2b.toml"), "--set", "protocol.periods=x",
                     "--dry-run"]) == 2
    assert "[protocol] periods: expected a whole number, got 'x'" in capsys.readouterr().err


def test_cli_dry_run_prints_the_plan_and_computes_nothing(monkeypatch, tmp_path, capsys):
    _forbid(monkeypatch, scenes, ["run_scene"])
    rc = cli.main(["run", str(SCENES / "fig2a.toml"), "--dry-run", "--out", str(tmp_path / "o"),
                   "--set", "protocol.periods=50"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "1. intensity: I(n), n = 0..50" in out and "no integrator is built" in out
    assert "313600 points x 100 periods" in out  # the pattern's own periods and M
    assert not (tmp_path / "o").exists()


def test_consistency_rules_return_copies_and_never_mutate_their_input(monkeypatch):
    """Every consistency rule returns the tables normalised without touching its argument
    (checked on each call), and `parse_scene` leaves the raw tables as they were."""
    import copy

    from tumbler_ode.scenes import parse

    calls = []

    def checked(rule):
        def wrapped(d, g):
            before = copy.deepcopy(d)
            out = rule(d, g)
            assert d == before, rule.__name__
            calls.append(rule.__name__)
            return out
        return wrapped

    names = {r.__name__ for r in parse._RULES}
    monkeypatch.setattr(parse, "_RULES", tuple(checked(r) for r in parse._RULES))
    raws = [tomllib.loads(f.read_text()) for f in sorted(SCENES.glob("*.toml"))]
    raws += [_base(), _base(method={"kind": "scipy"}, outputs={"comparison": {}}),
             _base(tracers={"kind": "grid", "n": 4}, outputs={"poincare": {"periods": 2}}),
             _base(effects={"flowing_layer": False}, tracers={"kind": "grid", "n": 4},
                   outputs={"trajectories": {}})]
    for raw in raws:
        frozen = copy.deepcopy(raw)
        scenes.parse_scene(raw, "scene.toml")
        assert raw == frozen
    assert set(calls) == names
    # the normalisations themselves: eps -> eps_z = eps_x, the default M, the default
    # periods of an output, no layer depth without the flowing layer
    s = scenes.parse_scene(_base(), "scene.toml")
    assert s["tumbler"] == {"eps_z": 0.15, "eps_x": 0.15} and s.tracers["M"] == 2
    assert s.outputs["intensity"]["periods"] == 3
    rigid_raw = _base(effects={"flowing_layer": False}, tracers={"kind": "grid", "n": 4},
                      outputs={"trajectories": {}})
    assert scenes.parse_scene(rigid_raw, "scene.toml")["tumbler"] == {}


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


def test_runner_takes_file_names_and_cost_from_the_plan(monkeypatch, tmp_path):
    """The plan is the only description of a step: a plan that lists other figure formats
    gets those files, and the manifest records the plan's cost."""
    import dataclasses

    cls = scenes.OUTPUTS["pattern"]
    real = cls.plan

    def plan(self, scene, ctx):
        return dataclasses.replace(real(self, scene, ctx), files=("pattern.svg",), maps=12345)

    monkeypatch.setattr(cls, "plan", plan)
    s = scenes.parse_scene(_base(outputs={"pattern": {"M": 2, "periods": 1}}), "scene.toml")
    res = scenes.run_scene(s, tmp_path)
    assert _written(res.directory) == {"pattern.svg", "manifest.json"}
    m = json.loads((res.directory / "manifest.json").read_text())
    assert m["steps"][0]["maps"] == m["plan"][0]["maps"] == 12345
    assert m["steps"][0]["files"] == ["pattern.svg"]


@pytest.mark.parametrize("extra", [True, False], ids=["unplanned file", "missing file"])
def test_a_step_that_does_not_write_its_planned_files_fails_the_run(extra, monkeypatch,
                                                                    tmp_path):
    cls = scenes.OUTPUTS["intensity"]
    real = cls.run

    def run(self, step, scene, eng, tmp):
        summary = real(self, step, scene, eng, tmp)
        if extra:
            (tmp / "stray.txt").write_text("not in the plan")
        else:
            (tmp / "intensity.csv").unlink()
        return summary

    monkeypatch.setattr(cls, "run", run)
    s = scenes.parse_scene(_base(), "scene.toml")
    with pytest.raises(RuntimeError, match="step intensity wrote .* its plan lists"):
        scenes.run_scene(s, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_failed_run_leaves_no_output_looking_complete(monkeypatch, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["run", str(SCENES / "fig2b.toml"), "--out", str(out)] + sum(
        (["--set", s] for s in SMALL), [])
    assert cli.main(args) == 0
    good = json.loads((out / "fig2b" / "manifest.json").read_text())
    capsys.readouterr()

    def fail(*a, **k):
        raise RuntimeError("simulated solver failure")

    monkeypatch.setattr(scenes.OUTPUTS["poincare"], "run", fail)  # after intensity, pattern
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert "run failed" in err and "simulated solver failure" in err and err.count("\n") == 1
    # the earlier complete output is untouched, and no partial folder is left behind
    assert json.loads((out / "fig2b" / "manifest.json").read_text()) == good
    assert sorted(p.name for p in out.iterdir()) == ["fig2b"]
    # a first run that fails leaves nothing at all
    assert cli.main(args[:3] + [str(tmp_path / "fresh")] + args[4:]) == 2
    assert list((tmp_path / "fresh").iterdir()) == []


def test_out_folder_that_is_not_a_scene_output_is_refused(tmp_path):
    (tmp_path / "fig2b").mkdir()
    (tmp_path / "fig2b" / "precious.txt").write_text("keep me")
    s = scenes.load_scene(SCENES / "fig2b.toml", SMALL)
    with pytest.raises(scenes.SceneError, match=r"--out: .* not the output folder of a scene"):
        scenes.run_scene(s, tmp_path)
    assert (tmp_path / "fig2b" / "precious.txt").read_text() == "keep me"


def test_overrides_parse_toml_values_or_strings():
    raw = scenes.apply_overrides({"method": {}}, ["method.kind=diffrax", "method.rtol=1e-8",
                                                  "method.events=false",
                                                  "outputs.pattern.formats=['png', 'pdf']"])
    assert raw == {"method": {"kind": "diffrax", "rtol": 1e-8, "events": False},
                   "outputs": {"pattern": {"formats": ["png", "pdf"]}}}


def test_manifest_records_scene_versions_plan_timings(tmp_path):
    s = scenes.parse_scene(_base(description="demo"), "scene.toml")
    res = scenes.run_scene(s, tmp_path)
    m = json.loads((res.directory / "manifest.json").read_text())
    assert m["scene"]["protocol"]["theta_z_deg"] == 45.0 and m["scene"]["description"] == "demo"
    assert m["scene"]["name"] == "scene" and m["scene"]["method"] == {"kind": "exact"}
    assert m["versions"]["tumbler_ode"] and m["versions"]["jax"]
    assert m["plan"][0]["name"] == "intensity" and m["steps"][0]["maps"] == 2 * 3 * 64
    assert set(m["timings"]) == {"total_s", "intensity"}
    assert m["files"][-1] == "manifest.json" and m["complete"] is True
    # the recorded scene is a complete, valid scene that reproduces itself
    assert scenes.parse_scene(m["scene"], "manifest.json").as_dict() == m["scene"]


def test_docs_list_every_key():
    doc = (ROOT / "docs" / "SCENES.md").read_text()
    block = re.search(r"<!-- BEGIN KEYS.*?-->\n(.*)<!-- END KEYS -->", doc, re.S)
    assert block is not None
    assert block.group(1).strip() == scenes.schema_reference().strip()
    for table, keys in scenes.SCHEMA.items():
        for k in keys:
            assert f"`{k}`" in block.group(1), (table, k)


# --------------------------------------------------------------------------------------
# Dynamics outputs: periodic orbits, continuation, manifolds (issue 18)
# --------------------------------------------------------------------------------------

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
    assert _written(res.directory) == {"orbits.json", "orbits.csv", "manifest.json"}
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
    # the bulk-zone point and the layer-cap point of issue 18 (trace -6.7356)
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
    _forbid_integrators(monkeypatch)
    s = scenes.parse_scene(json.loads(json.dumps(ORBIT_RAW)), "orbits.toml")
    steps = scenes.plan_scene(s)
    assert [st.name for st in steps] == ["orbits", "branch", "manifolds"]
    assert not any(st.integrator for st in steps)
    assert "reused" in steps[1].computes and "reused" in steps[2].computes
    res = scenes.run_scene(s, tmp_path)
    assert _written(res.directory) == _expected(steps) == set(res.files)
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
    assert doc["orbits"][0]["trace"] == pytest.approx(-6.7356, abs=1e-4)  # issue 18's value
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

    _forbid(monkeypatch, po, ["periodic_orbits", "shell_newton", "orbit_report"])
    _forbid(monkeypatch, co, ["continue_orbit"])
    _forbid(monkeypatch, mf, ["manifold", "homoclinic_points"])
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
