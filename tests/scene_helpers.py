"""What the scene tests share: the example scenes, their small variants, a valid raw scene
(`base_scene`), spies that forbid a function (`forbid`), TOML text of tables (`to_toml`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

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

#: Small variants of the diffusion, Péclet-sweep and PWI scenes: 4 volume tracers,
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


def written(run_dir: Path) -> set[str]:
    return {p.name for p in run_dir.iterdir()}


def expected_files(steps) -> set[str]:
    return {f for st in steps for f in st.files} | {"manifest.json"}


def base_scene(**over) -> dict:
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


def forbid(monkeypatch, module, names):
    for n in names:
        def boom(*a, _n=n, **k):
            raise AssertionError(f"{module.__name__}.{_n} must not be called")
        monkeypatch.setattr(module, n, boom)


def forbid_integrators(monkeypatch):
    from tumbler_ode.integrators import diffrax_ivp as integrate
    from tumbler_ode.integrators import scipy_ivp as reference

    forbid(monkeypatch, integrate, ["rotate", "rotate_with_stats", "period_map",
                                     "period_map_with_stats"])
    forbid(monkeypatch, reference, ["rotate", "rotate_with_stats", "period_map",
                                     "period_map_with_stats"])
    forbid(monkeypatch, rigid, ["rotate_diffrax", "rotate_scipy"])
    return integrate.compile_count()


def spy_sde_machinery(monkeypatch):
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
    forbid(monkeypatch, diffusion, ["period_map", "trajectory", "diffuse", "_integrate",
                                     "_run"])
    return built


def to_toml(d: dict, prefix="") -> str:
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
            lines.append(to_toml(v, name + "."))
    return "\n".join(lines) + "\n"


def in_half_ball(p) -> bool:
    """Whether every point lies in the closed lower half ball."""
    return bool((np.linalg.norm(p, axis=-1) <= 1.0 + 1e-12).all() and (p[..., 1] <= 0.0).all())
