"""The engine of a scene (`tumbler_ode.scenes.engine`): the SDE streamed period by period, one
rotation of the SDE method, the order of the rotations.
"""

from __future__ import annotations

import numpy as np
import pytest
from scene_helpers import SCENES, SMALL_FOR, base_scene, in_half_ball

from tumbler_ode import methods, scenes
from tumbler_ode.core import exact
from tumbler_ode.core.protocol import Protocol
from tumbler_ode.scenes import engine


@pytest.mark.slow  # a second SDE compilation (period_map, one period)
def test_sde_engine_streamed_period_by_period_is_one_call():
    """`Engine.advance` passes the periods done as `first_period`: streaming the SDE
    period by period draws exactly the Brownian paths of one trajectory call."""
    s = scenes.load_scene(SCENES / "diffusion_fig2b.toml", SMALL_FOR["diffusion_fig2b"])
    eng = engine.Engine(s)
    p0, _ = scenes.tracer_points(s)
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
        assert r.success.all() and in_half_ball(r.points)
        assert np.abs(r.points - np.asarray(exact.rotate(p, axis, 0.15, 1.0))).max() < 0.02
        assert not np.array_equal(m.rotate(p, axis, 0.15, 1.0, index=1).points, r.points)


def test_order_xz_is_x_first(tmp_path):
    pts = [[0.3, -0.5, 0.2], [-0.1, -0.05, 0.6], [0.0, -0.9, 0.1]]
    raw = base_scene(tumbler={"eps_z": 0.15, "eps_x": 0.3},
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
