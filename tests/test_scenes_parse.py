"""Reading a scene (`tumbler_ode.scenes.parse` and the outputs' `check`): malformed scenes
give one-line errors naming the key (API and CLI), the rules never mutate their input,
overrides.
"""

from __future__ import annotations

import json
import tomllib

import pytest
from scene_helpers import SCENES, base_scene, to_toml

from tumbler_ode import cli, scenes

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
    # diffusion, the Péclet sweep, the PWI
    (dict(effects={"diffusion": 1e-3}), "[effects] diffusion:", "needs [method] kind = 'sde'"),
    (dict(effects={"diffusion": -1.0}), "[effects] diffusion:", "must be >= 0"),
    (dict(effects={"diffusion_where": "bulk"}), "[effects] diffusion_where:",
     "expected one of ['layer', 'everywhere']"),
    (dict(effects={"diffusion_bulk": 1e-4}), "[effects] diffusion_bulk:",
     "only used with [method] kind = 'sde' or 'split'"),
    (dict(method={"kind": "split"}, effects={"diffusion": 1e-3, "diffusion_bulk": -1e-4}),
     "[effects] diffusion_bulk:", "must be >= 0"),
    (dict(method={"kind": "split"}, effects={"diffusion": 1e-3, "diffusion_bulk": 1e-4,
                                             "diffusion_where": "everywhere"}),
     "[effects] diffusion_bulk:", "conflicts with where='everywhere'"),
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
    # periodic orbits, continuation, manifolds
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
        scenes.parse_scene(base_scene(**edit), source="scene.toml")
    msg = str(e.value)
    assert isinstance(e.value, ValueError)
    assert "\n" not in msg
    assert msg.startswith(f"scene.toml: {key}"), msg
    assert problem in msg, msg


@pytest.mark.parametrize("edit,key,problem", MALFORMED[::3], ids=[m[1] for m in MALFORMED[::3]])
def test_cli_malformed_scene_exit_2_one_line_no_output(edit, key, problem, tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(to_toml(base_scene(**edit)))
    assert tomllib.loads(f.read_text()) == json.loads(json.dumps(base_scene(**edit)))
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


def test_consistency_rules_return_copies_and_never_mutate_their_input(monkeypatch):
    """Every consistency rule (of the method and the tracers, and each output's `check`)
    returns the tables normalised without touching its argument (checked on each call), and
    `parse_scene` leaves the raw tables as they were."""
    import copy

    from tumbler_ode.scenes import parse

    calls = []

    def checked(rule, name):
        def wrapped(*args):
            d = args[-2]
            before = copy.deepcopy(d)
            out = rule(*args)
            assert d == before, name
            calls.append(name)
            return out
        return wrapped

    names = {r.__name__ for r in parse._RULES} | {f"{k}.check" for k in scenes.OUTPUTS}
    monkeypatch.setattr(parse, "_RULES", tuple(checked(r, r.__name__) for r in parse._RULES))
    for k, cls in scenes.OUTPUTS.items():
        monkeypatch.setattr(cls, "check", checked(cls.check, f"{k}.check"))
    raws = [tomllib.loads(f.read_text()) for f in sorted(SCENES.glob("*.toml"))]
    raws += [base_scene(), base_scene(method={"kind": "scipy"}, outputs={"comparison": {}}),
             base_scene(tracers={"kind": "grid", "n": 4}, outputs={"poincare": {"periods": 2}}),
             base_scene(effects={"flowing_layer": False}, tracers={"kind": "grid", "n": 4},
                        outputs={"trajectories": {}}),
             base_scene(outputs={"ftle": {"periods": 2}})]
    for raw in raws:
        frozen = copy.deepcopy(raw)
        scenes.parse_scene(raw, "scene.toml")
        assert raw == frozen
    assert set(calls) == names
    # the normalisations themselves: eps -> eps_z = eps_x, the default M, the default
    # periods of an output, no layer depth without the flowing layer
    s = scenes.parse_scene(base_scene(), "scene.toml")
    assert s["tumbler"] == {"eps_z": 0.15, "eps_x": 0.15} and s.tracers["M"] == 2
    assert s.outputs["intensity"]["periods"] == 3
    rigid_raw = base_scene(effects={"flowing_layer": False}, tracers={"kind": "grid", "n": 4},
                           outputs={"trajectories": {}})
    assert scenes.parse_scene(rigid_raw, "scene.toml")["tumbler"] == {}


def test_overrides_parse_toml_values_or_strings():
    raw = scenes.apply_overrides({"method": {}}, ["method.kind=diffrax", "method.rtol=1e-8",
                                                  "method.events=false",
                                                  "outputs.pattern.formats=['png', 'pdf']"])
    assert raw == {"method": {"kind": "diffrax", "rtol": 1e-8, "events": False},
                   "outputs": {"pattern": {"formats": ["png", "pdf"]}}}


@pytest.mark.parametrize("kind", ["split", "sde"])
def test_diffusion_bulk_reaches_the_method(kind, tmp_path):
    # the scene key is the method's D_bulk (the skew interface rule), not silently dropped
    from tumbler_ode import methods

    f = tmp_path / "skew.toml"
    f.write_text(to_toml(base_scene(method={"kind": kind, "seed": 3},
                                    effects={"diffusion": 1e-3, "diffusion_bulk": 1e-4})))
    s = scenes.load_scene(f)
    m = scenes.scene_method(s)
    assert isinstance(m, methods.Split if kind == "split" else methods.SDE)
    assert float(m.D_bulk) == 1e-4 and float(m.D) == 1e-3 and m.where == "layer"
    assert "D_bulk=0.0001" in m.describe()
