"""The public API follows one convention: the subject first (`points`, `rbar`, `q`), then the
`protocol`, then `periods`; no positional (eps, theta) quadruples; one method registry."""

from __future__ import annotations

import importlib
import inspect
import re
from pathlib import Path

import numpy as np
import pytest

from tumbler_ode import Protocol, methods

#: Modules whose public functions take a blinking protocol.
MODULES = [
    "tumbler_ode.core.exact",
    "tumbler_ode.core.mpref",
    "tumbler_ode.integrators.diffrax_ivp",
    "tumbler_ode.integrators.scipy_ivp",
    "tumbler_ode.integrators.rigid",
    "tumbler_ode.integrators.pwi",
    "tumbler_ode.analysis.continuation",
    "tumbler_ode.analysis.periodic_orbits",
    "tumbler_ode.analysis.manifolds",
    "tumbler_ode.effects.diffusion",
    "tumbler_ode.analysis.compare",
    "tumbler_ode.analysis.mixing",
    "tumbler_ode.analysis.dynamics",
    "tumbler_ode.analysis.volume",
    "tumbler_ode.plotting",
    "tumbler_ode.study.run",
]
#: Parameter names of the old positional protocol (a swap of two of them failed silently):
#: no public function takes a rotation angle of the protocol as a loose number. (Layer
#: depths alone may be: they fix the geometry of the volume bins; angle grids in degrees
#: may be: `study_params` takes the study's axes at the user's edge.)
OLD = {"theta_z", "theta_x"}


def _public_functions():
    for name in MODULES:
        mod = importlib.import_module(name)
        for fname in getattr(mod, "__all__", []):
            f = getattr(mod, fname)
            if inspect.isfunction(f):
                yield f"{name}.{fname}", f


FUNCS = list(_public_functions())


@pytest.mark.parametrize(("name", "f"), FUNCS, ids=[n for n, _ in FUNCS])
def test_subject_then_protocol_then_periods(name, f):
    params = list(inspect.signature(f).parameters)
    if "protocol" not in params:
        # no protocol: must not take the old positional quadruple either
        assert not (OLD & set(params)), f"{name} takes {sorted(OLD & set(params))}"
        return
    i = params.index("protocol")
    assert i <= 3, f"{name}: protocol is argument {i}"
    # before the protocol only the subject (points, a chart point q, an orbit, the shell
    # rbar, tracer colours): nothing that belongs to the protocol or the period count
    assert not ({"eps", "theta", "periods", "period", "method"} & set(params[:i])), \
        f"{name}: {params[:i]} before protocol"
    assert not (OLD & set(params)), f"{name} still takes {sorted(OLD & set(params))}"
    for k in ("periods", "period"):
        if k in params:
            assert params.index(k) == i + 1, f"{name}: {k} is not right after protocol"


def test_enough_functions_walked():
    with_protocol = [n for n, f in FUNCS if "protocol" in inspect.signature(f).parameters]
    assert len(with_protocol) >= 25, with_protocol


def test_protocol_is_a_frozen_pytree():
    import jax

    p = Protocol.symmetric_deg(0.15, 30.0, 60.0)
    leaves, tree = jax.tree_util.tree_flatten(p)
    assert len(leaves) == 4 and jax.tree_util.tree_unflatten(tree, leaves) == p
    with pytest.raises(AttributeError):  # frozen
        p.eps_z = 0.1
    assert p.is_symmetric and p.eps == 0.15
    np.testing.assert_allclose([p.theta_z_deg, p.theta_x_deg], [30.0, 60.0], rtol=1e-15)
    q = Protocol.from_degrees(0.15, 0.05, 30.0, 60.0, order="xz")
    assert not q.is_symmetric and q.steps()[0][0] == "x"
    with pytest.raises(ValueError, match="eps_z == eps_x"):
        q.eps  # noqa: B018
    with pytest.raises(ValueError, match="order"):
        Protocol(0.1, 0.1, 1.0, 1.0, order="yz")
    with pytest.raises(ValueError, match="theta_x_deg"):
        Protocol.symmetric_deg(0.1, 30.0, -5.0)
    with pytest.raises(ValueError, match="eps_x"):
        Protocol(0.1, 1.5, 1.0, 1.0)
    with pytest.raises(ValueError, match="number"):
        Protocol(0.1, 0.1, True, 1.0)


def test_xz_order_is_the_conjugated_zx_map():
    """x first = S . (z first with the roles swapped) . S, S: (x, y, z) -> (z, y, x)."""
    from tumbler_ode.core import exact

    pts = np.array([[0.1, -0.3, 0.2], [0.0, -0.5, 0.1], [0.4, -0.1, -0.6]])
    xz = Protocol(0.15, 0.05, 0.7, 1.9, order="xz")
    zx_swapped = Protocol(0.05, 0.15, 1.9, 0.7)
    a = np.asarray(exact.period_map(pts, xz, 3))
    b = np.asarray(exact.period_map(pts[:, ::-1], zx_swapped, 3))[:, ::-1]
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)


def test_registry_builds_every_method_and_refuses_unknown_names():
    assert set(methods.METHODS) == {"exact", "diffrax", "scipy", "rigid", "pwi", "sde", "split",
                                    "segregation"}
    for name, cls in methods.METHODS.items():
        m = methods.method_from_name(name)
        assert isinstance(m, cls) and m.to_dict()["name"] == name
    with pytest.raises(ValueError, match="did you mean 'diffrax'"):
        methods.method_from_name("difrax")
    with pytest.raises(ValueError, match="no option 'solver'"):
        methods.method_from_name("scipy", solver="RK45")
    assert methods.method_options("scipy", solver="RK45") == {"method": "RK45"}


def test_every_method_has_the_same_contract():
    pts = np.array([[0.1, -0.3, 0.2], [0.0, -0.5, 0.1]])
    p = Protocol.symmetric_deg(0.15, 30.0, 60.0)
    ex = methods.Exact().period_map(pts, p, 1)
    for m in (methods.Diffrax(), methods.Scipy()):
        r = m.period_map(pts, p, 1)
        assert type(r) is type(ex) and r.success.all()
        np.testing.assert_allclose(r.points, ex.points, atol=1e-8)
        assert (r.nfev > 0).all() and (r.crossings >= 0).all()
        assert set(r.to_dict()) >= {"points", "success", "nfev", "messages"}


def test_no_name_dispatch_outside_the_registry():
    """Method names are compared with strings only in the `methods` package (and the
    scene SCHEMA, which lists the names a file may use)."""
    root = Path(__file__).resolve().parents[1] / "tumbler_ode"
    pat = re.compile(r"""(kind|method|backend)\s*==\s*["'](exact|diffrax|scipy|rigid)["']""")
    bad = []
    for f in root.rglob("*.py"):
        if f.relative_to(root).parts[0] == "methods":
            continue
        for i, line in enumerate(f.read_text().splitlines(), 1):
            if pat.search(line):
                bad.append(f"{f.relative_to(root)}:{i}: {line.strip()}")
    assert not bad, "\n".join(bad)
