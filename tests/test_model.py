"""model.py: layer depth, region test, velocity field, domain checks; CLI basics."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_points

from tumbler_ode import cli
from tumbler_ode.core import model


def test_delta_is_symmetric_in_x_and_z_and_scales_with_eps():
    p = random_points(100, seed=1)
    dz = np.asarray(model.delta(p, "z", 0.15))
    dx = np.asarray(model.delta(p, "x", 0.15))
    np.testing.assert_allclose(dz, dx, rtol=1e-15)
    np.testing.assert_allclose(dz, 0.15 * np.sqrt(1 - p[:, 0] ** 2 - p[:, 2] ** 2), rtol=1e-14)


def test_region_boundary_belongs_to_bulk():
    u, w = 0.3, 0.2
    d = float(model.delta_plane(u, w, 0.15))
    on = np.array([u, -d, w])
    assert not bool(model.in_layer(on, "z", 0.15))
    assert bool(model.in_layer(on + [0, 1e-12, 0], "z", 0.15))


def test_velocity_field_formulas():
    eps = 0.15
    p = np.array([[0.2, -0.01, 0.3], [0.2, -0.6, 0.3]])
    v = np.asarray(model.velocity(p, "z", eps))
    d = eps * np.sqrt(1 - 0.2**2 - 0.3**2)
    np.testing.assert_allclose(v[0], [(d - 0.01) / eps**2, 0.2 * -0.01 / d, 0.0], rtol=1e-14)
    np.testing.assert_allclose(v[1], [-0.6, -0.2, 0.0], rtol=1e-14)
    vx = np.asarray(model.velocity(p[:, [2, 1, 0]], "x", eps))
    np.testing.assert_allclose(vx, v[:, [2, 1, 0]], rtol=1e-14)


def test_velocity_numpy_and_jax_agree_and_are_finite_at_layer_ends():
    p = random_points(50, seed=2)
    a = model.velocity(p, "z", 0.05)
    b = model.velocity(jnp.asarray(p), "z", 0.05)
    assert isinstance(a, np.ndarray)
    np.testing.assert_allclose(a, np.asarray(b), rtol=1e-15)
    end = np.array([1.0, 0.0, 0.0])  # delta = 0 at the wall
    assert np.isfinite(np.asarray(model.velocity(end, "z", 0.15))).all()


def test_normal_velocity_jump_at_interface():
    # MODEL.md: normal velocity -x (layer side) vs -(1 - eps^2) x (bulk side)
    eps, u, w = 0.15, 0.4, 0.1
    L2 = 1 - w * w
    d = eps * np.sqrt(L2 - u * u)
    n = np.array([-eps * u / np.sqrt(L2 - u * u), 1.0])  # grad of g = y + delta
    for layer, factor in ((True, 1.0), (False, 1.0 - eps**2)):
        du, dy, _ = model.velocity_plane(u, -d, w, eps, layer=layer)
        assert abs(n @ np.array([du, dy]) - (-u * factor)) < 1e-12


def test_checks():
    assert model.in_domain([[0, -1, 0], [0, 0.1, 0]]).tolist() == [True, False]
    with pytest.raises(ValueError, match="eps_z must lie"):
        model.check_eps(-1, "eps_z")
    with pytest.raises(ValueError, match=r"index \(0, 1\)"):
        model.check_points(np.array([[[0, 0, 0], [2, 0, 0]]]))


def test_cli_map_prints_table(capsys):
    assert cli.main(["map", "--point", "0.3,-0.5,0.2", "--periods", "2"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("exact map") and len(out) == 5
    assert out[2].split()[2:] == ["0.300000000000000", "-0.500000000000000", "0.200000000000000"]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["map", "--point", "0.9,-0.5,0.2"], "outside the tumbler"),
        (["map", "--point", "0.3,-0.5"], "expected three numbers"),
        (["map", "--point", "0.1,-0.1,0", "--eps", "1.5"], "--eps must lie"),
        (["map", "--bogus"], "No such option"),
    ],
)
def test_cli_errors_are_one_line(argv, needle, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and err[0].startswith("tumbler-ode: error:")


def test_cli_version(capsys):
    assert cli.main(["version"]) == 0
    out = capsys.readouterr().out
    assert "jax 0.10.2" in out and "float64 enabled: True" in out
