"""The plan of a scene (`tumbler_ode.scenes.plan`): it computes only what the outputs need
(spies: an exact-only scene never touches an integrator, a deterministic one never builds
the SDE machinery), and `--dry-run` prints it and computes nothing.
"""

from __future__ import annotations

import subprocess
import sys

import pytest
from scene_helpers import (
    ROOT,
    SCENES,
    SDE_SMALL,
    SMALL,
    SMALL_FOR,
    base_scene,
    forbid,
    forbid_integrators,
    spy_sde_machinery,
    to_toml,
)

from tumbler_ode import cli, methods, scenes


def test_diffusion_scene_plans_the_sde():
    s = scenes.load_scene(SCENES / "diffusion_fig2b.toml", SDE_SMALL)
    assert isinstance(scenes.scene_method(s), methods.SDE)
    steps = scenes.plan_scene(s)
    assert all(st.integrator for st in steps)
    assert "trajectory" in steps[0].stores and steps[0].points == 4
    assert "Pe = 1000" in scenes.format_plan(s, steps)


def test_exact_only_scene_never_calls_an_integrator(monkeypatch, tmp_path):
    from tumbler_ode.integrators import diffrax_ivp as integrate

    before = forbid_integrators(monkeypatch)
    s = scenes.load_scene(SCENES / "fig2b.toml", SMALL)
    steps = scenes.plan_scene(s)
    assert not any(st.integrator for st in steps)
    scenes.run_scene(s, tmp_path)
    assert integrate.compile_count() == before


@pytest.mark.parametrize("name", ["fig2b", "rigid_rotation", "pwi_exceptional_set"])
def test_deterministic_scenes_never_build_sde_machinery(name, monkeypatch, tmp_path):
    built = spy_sde_machinery(monkeypatch)
    s = scenes.load_scene(SCENES / f"{name}.toml", SMALL_FOR[name])
    assert not isinstance(scenes.scene_method(s), methods.SDE)
    scenes.run_scene(s, tmp_path)
    assert built == []


@pytest.mark.slow  # one diffrax compilation
def test_diffrax_scene_never_builds_sde_machinery(monkeypatch, tmp_path):
    built = spy_sde_machinery(monkeypatch)
    s = scenes.load_scene(SCENES / "exact_vs_diffrax.toml", SMALL_FOR["exact_vs_diffrax"])
    scenes.run_scene(s, tmp_path)
    assert built == []


@pytest.mark.slow  # a fresh interpreter compiles the exact kernels again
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

    before = forbid_integrators(monkeypatch)
    built = spy_sde_machinery(monkeypatch)
    s = scenes.load_scene(SCENES / "pwi_exceptional_set.toml", SMALL_FOR["pwi_exceptional_set"])
    steps = scenes.plan_scene(s)
    assert not any(st.integrator for st in steps)
    assert "no integrator is built" in scenes.format_plan(s, steps)
    scenes.run_scene(s, tmp_path)
    assert integrate.compile_count() == before and built == []


def test_cli_dry_run_prints_the_plan_and_computes_nothing(monkeypatch, tmp_path, capsys):
    forbid(monkeypatch, scenes, ["run_scene"])
    rc = cli.main(["run", str(SCENES / "fig2a.toml"), "--dry-run", "--out", str(tmp_path / "o"),
                   "--set", "protocol.periods=50"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "1. intensity: I(n), n = 0..50" in out and "no integrator is built" in out
    assert "313600 points x 100 periods" in out  # the pattern's own periods and M
    assert not (tmp_path / "o").exists()


def test_split_scene_estimate_counts_the_split_steps(tmp_path):
    # the split scheme's rate is per grid step: the plan's estimate is the scheme's own
    # (`splitting.estimate`) for the same tracers and periods, not one map per rotation
    from tumbler_ode.effects import splitting

    f = tmp_path / "split.toml"
    f.write_text(to_toml(base_scene(method={"kind": "split", "dt": 0.05},
                                    effects={"diffusion": 1e-3},
                                    tracers={"kind": "volume", "K": 2, "N": 4, "M": 2,
                                             "Mr": 1},
                                    protocol={"theta_z_deg": 45.0, "theta_x_deg": 65.0,
                                              "periods": 7})))
    s = scenes.load_scene(f)
    est = scenes.estimate_plan(s, scenes.plan_scene(s))
    (step,) = scenes.plan_scene(s)
    own = splitting.estimate(step.points, scenes.scene_protocol(s), 7, 0.05)
    assert est.maps == pytest.approx(own.maps, rel=1e-12)
    assert est.method == own.method == "split"   # the same stated rate per step
