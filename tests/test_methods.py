"""The methods package (`tumbler_ode.methods`): one contract, abstract or final; every call
returns an `IntegrationResult`; the capabilities say what a method is; no code outside the
package dispatches on a method's type or name."""

from __future__ import annotations

import ast
import dataclasses
import inspect
from pathlib import Path

import numpy as np
import pytest

from tumbler_ode import Protocol, methods
from tumbler_ode.integrators.result import STOCHASTIC_FIELDS, IntegrationResult, empty_result
from tumbler_ode.methods.base import Method, trajectory_by_periods
from tumbler_ode.scenes import parse

ROOT = Path(__file__).resolve().parents[1] / "tumbler_ode"
PTS = np.array([[0.1, -0.3, 0.2], [0.0, -0.5, 0.1], [-0.2, -0.1, 0.4]])
PROTO = Protocol.symmetric_deg(0.15, 30.0, 60.0)

#: One instance of every registered method but the diffrax ones, cheap to run on three
#: points (the stochastic ones compile for a minute: slow).
CHEAP = {
    "exact": methods.Exact(),
    "scipy": methods.Scipy(rtol=1e-8, atol=1e-10),
    "rigid": methods.Rigid(),
    "pwi": methods.PWI(),
    "split": methods.Split(D=1e-3, seed=3),
    "segregation": methods.Segregation(S=0.0, D=1e-3, seed=2),
}
NAMES = [pytest.param(k, marks=pytest.mark.slow) if CHEAP[k].is_stochastic else k
         for k in sorted(CHEAP)]


def test_the_registry_holds_every_method_class():
    """Every final class of the package is registered under its own name."""
    classes = {c for c in vars(methods).values()
               if inspect.isclass(c) and issubclass(c, Method) and c is not Method}
    assert classes == set(methods.METHODS.values())
    assert all(methods.METHODS[c.name] is c for c in classes)
    assert set(CHEAP) | {"diffrax", "sde"} == set(methods.METHODS)


def test_method_is_abstract_and_every_method_final():
    with pytest.raises(TypeError):
        Method()  # type: ignore[abstract]
    abstract = set(Method.__abstractmethods__)
    assert abstract >= {"rotate", "period_map", "trajectory", "integrated", "describe"}
    concrete = [k for k, v in vars(Method).items()
                if callable(v) and not k.startswith("__") and k not in abstract]
    assert concrete, "the base's concrete methods (options, to_dict) were not found"
    for cls in methods.METHODS.values():
        assert cls.__bases__ == (Method,), cls
        assert cls.__subclasses__() == [], f"{cls.__name__} is subclassed: not final"
        assert not cls.__abstractmethods__, cls
        for k in concrete:
            assert k not in vars(cls), f"{cls.__name__} overrides the concrete {k}"
        for k in ("rotate", "period_map", "trajectory"):
            sig = inspect.signature(getattr(cls, k))
            key = "index" if k == "rotate" else "first_period"
            assert sig.parameters[key].kind is inspect.Parameter.KEYWORD_ONLY, (cls, k)
            assert sig.parameters[key].default == 0, (cls, k)


@pytest.mark.parametrize("name", NAMES)
def test_every_call_returns_an_integration_result(name):
    m = CHEAP[name]
    r = m.period_map(PTS, PROTO, 2)
    o = m.rotate(PTS, "x", 0.15, 1.1)
    t = m.trajectory(PTS, PROTO, 2)
    for res in (r, o, t):
        assert type(res) is IntegrationResult and res.success.all()
        assert res.success.shape == (3,)
    assert t.points.shape == (3, 3, 3)
    np.testing.assert_array_equal(t.points[0], PTS)
    np.testing.assert_array_equal(t.points[-1], r.points)
    extras = {k for k in STOCHASTIC_FIELDS if getattr(r, k) is not None}
    assert bool(extras) == m.is_stochastic, extras
    assert set(r.to_dict()) >= {"points", "success", "messages"} | extras


@pytest.mark.parametrize("name", NAMES)
def test_the_random_stream_is_keyed_by_the_period(name):
    """A stochastic method streamed period by period draws the numbers of one call and a
    later period draws others; a deterministic one ignores `first_period` and `index`."""
    m = CHEAP[name]
    two = m.period_map(PTS, PROTO, 2).points
    later = m.period_map(PTS, PROTO, 2, first_period=3).points
    streamed = m.period_map(m.period_map(PTS, PROTO, 1).points, PROTO, 1,
                            first_period=1).points
    np.testing.assert_array_equal(streamed, two)
    rot = m.rotate(PTS, "z", 0.15, 0.8, index=5).points
    assert np.array_equal(later, two) != m.is_stochastic
    assert np.array_equal(rot, m.rotate(PTS, "z", 0.15, 0.8).points) != m.is_stochastic


def test_the_capabilities_match_the_methods():
    for cls in methods.METHODS.values():
        fields = {f.name for f in dataclasses.fields(cls)}
        assert cls.is_stochastic == ("seed" in fields), cls
        assert cls.diffuses == hasattr(cls, "with_diffusion"), cls
        assert not cls.diffuses or {"D", "where"} <= fields, cls
        assert not cls.closed_form or not cls().integrated, cls
        assert not cls.is_exact_map or cls.closed_form, cls
    # the method that reads no layer depth gives the same numbers for any depth
    m = methods.PWI()
    assert not m.uses_layer_depth
    other = Protocol.symmetric_deg(0.4, 30.0, 60.0)
    np.testing.assert_array_equal(m.period_map(PTS, PROTO, 2).points,
                                  m.period_map(PTS, other, 2).points)
    e = methods.Exact()
    assert not np.array_equal(e.period_map(PTS, PROTO, 2).points,
                              e.period_map(PTS, other, 2).points)


def test_a_failed_period_stays_failed_in_a_trajectory():
    """A deterministic trajectory built period by period (`trajectory_by_periods`) keeps a
    point that failed NaN, with its code, and does not integrate it again."""
    calls = []

    class FailsOnce:
        """A period map that fails for points with x < 0 (code 103) the first time."""

        def period_map(self, points, protocol, periods=1):
            calls.append(len(points))
            r = empty_result(np.asarray(points) * 0.5)
            bad = (np.asarray(points)[:, 0] < 0) & (len(calls) == 1)
            return r._replace(success=~bad, result=np.where(bad, 103, 0))

    t = trajectory_by_periods(FailsOnce(), PTS, PROTO, 3)   # type: ignore[arg-type]
    assert calls == [3, 2, 2]
    assert t.success.tolist() == [True, True, False] and t.result.tolist() == [0, 0, 103]
    assert np.isnan(t.points[1:, 2]).all() and not np.isnan(t.points[:, :2]).any()
    np.testing.assert_array_equal(t.points[-1, :2], PTS[:2] / 8)
    # a failure in the middle of a real method's trajectory is that of its period map
    m = methods.Rigid()
    np.testing.assert_array_equal(m.trajectory(PTS, PROTO, 2).points[-1],
                                  m.period_map(m.period_map(PTS, PROTO, 1).points, PROTO,
                                               1).points)


def test_the_scene_turns_a_method_error_into_its_error(monkeypatch):
    """The `[method]` table is built through the registry while the scene is read; the
    method's `ValueError` is the scene's error, naming the table."""
    raw = {"tumbler": {"eps": 0.15},
           "protocol": {"theta_z_deg": 30.0, "theta_x_deg": 60.0, "periods": 2},
           "tracers": {"kind": "points", "points": PTS.tolist()},
           "method": {"kind": "diffrax"}, "outputs": {"trajectories": {}}}
    assert parse.parse_scene(raw, "t.toml").method["solver"] == "tsit5"

    def refuse(*_a, **_k):
        raise ValueError("not this one")

    monkeypatch.setattr(methods, "method_from_table", refuse)
    with pytest.raises(parse.SceneError, match=r"t\.toml: \[method\]: not this one"):
        parse.parse_scene(raw, "t.toml")


# --------------------------------------------------------------------------------------
# No dispatch on a method's type or name outside the package


#: The method types (the base, every registered class) and the names of the registry.
_TYPES = {"Method"} | {c.__name__ for c in methods.METHODS.values()}
_NAMES = set(methods.METHODS)


def _dispatch(source: str) -> list[int]:
    """Lines of `source` that ask `isinstance`/`issubclass` about a method type, or compare
    a `kind`, `method`, `backend` or `name` with a registry name."""
    hits = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and \
                node.func.id in ("isinstance", "issubclass") and len(node.args) == 2:
            used = {n.id for n in ast.walk(node.args[1]) if isinstance(n, ast.Name)}
            used |= {n.attr for n in ast.walk(node.args[1]) if isinstance(n, ast.Attribute)}
            if used & _TYPES:
                hits.append(node.lineno)
        if isinstance(node, ast.Compare) and \
                all(isinstance(op, ast.Eq | ast.NotEq) for op in node.ops):
            sides = [node.left, *node.comparators]
            keys = {s.attr if isinstance(s, ast.Attribute) else getattr(s, "id", None)
                    for s in sides}
            subs = {s.slice.value for s in sides if isinstance(s, ast.Subscript)
                    and isinstance(s.slice, ast.Constant)}
            consts = {s.value for s in sides if isinstance(s, ast.Constant)}
            if consts & _NAMES and (keys | subs) & {"kind", "method", "backend", "name"}:
                hits.append(node.lineno)
    return hits


def test_the_dispatch_check_can_fail():
    src = ("if isinstance(m, SDE | Split): pass\n"
           "if issubclass(methods.METHODS[k], methods.Exact): pass\n"
           "if m.name == 'sde': pass\n"
           "if d['method']['kind'] != 'pwi': pass\n"
           "if isinstance(m, str) or m.is_stochastic or x == 'sde': pass\n")
    assert _dispatch(src) == [1, 2, 3, 4]


def test_no_dispatch_on_a_method_type_outside_the_package():
    bad = []
    for f in sorted(ROOT.rglob("*.py")):
        rel = f.relative_to(ROOT)
        if rel.parts[0] == "methods":
            continue
        bad += [f"{rel}:{i}" for i in _dispatch(f.read_text())]
    assert not bad, "\n".join(bad)
