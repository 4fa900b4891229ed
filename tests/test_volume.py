"""Mixing in the volume, the non-symmetric tumbler (`tumbler_ode.analysis.volume`)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from tumbler_ode.analysis import volume
from tumbler_ode.core import exact, model, shells
from tumbler_ode.core.protocol import Protocol

DEG = np.pi / 180


@pytest.mark.parametrize("eps_s", [0.15, 0.05])
def test_radial_bins_have_equal_bulk_volume(eps_s):
    edges = volume.radial_edges(eps_s, 6)
    area = lambda r: 2 * np.pi * r * (r + float(shells.y_c(r, eps_s)))
    vols = [quad(area, a, b, epsabs=1e-13)[0] for a, b in zip(edges[:-1], edges[1:], strict=True)]
    total = quad(area, eps_s, 1.0, epsabs=1e-13)[0]
    np.testing.assert_allclose(vols, total / 6, rtol=1e-6)
    assert edges[0] == pytest.approx(eps_s) and edges[-1] == pytest.approx(1.0)


def test_tracers_fill_every_bin_equally_and_start_segregated():
    K, N, M, Mr = 4, 6, 2, 2
    pr = Protocol(0.15, 0.05, 45 * DEG, 65 * DEG)
    pts, gray, _ = volume.seed_volume_tracers(pr, K, N, M, Mr)
    assert np.all(model.in_domain(pts))
    b = np.asarray(volume.volume_bin_index(pts, pr, K, N))
    assert np.all(b >= 0)
    np.testing.assert_array_equal(np.bincount(b, minlength=K * N * N), Mr * M * M)
    # every bin all gray or all black: I(0) = 1 exactly
    for k in range(K * N * N):
        assert len(set(gray[b == k])) == 1
    i0, left, _ = volume.volume_intensity(pts, gray, pr, K, N)
    assert i0 == pytest.approx(1.0, abs=1e-14) and left == 0


def test_nonsymmetric_curve_conserves_gray_and_leaves_shells():
    eps_z, eps_x, tz, tx = 0.15, 0.05, 45 * DEG, 65 * DEG
    vc = volume.intensity_curve_volume(Protocol(eps_z, eps_x, tz, tx), periods=20, K=3, N=6,
                                       M=2, Mr=2)
    assert vc.I[0, 0] == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_array_equal(vc.gray_in_bins + vc.gray_left_out, vc.n_gray)
    assert vc.n_gray == vc.n_tracers // 2
    assert np.all(np.isfinite(vc.I)) and vc.I[0, -1] < 0.5
    assert np.all(vc.left_out[0, 1:] > 0)  # some tracers are in a layer at sampling time
    # no invariant shells: bulk tracers change radius (in the symmetric case they do not)
    pts, _, _ = volume.seed_volume_tracers(Protocol(eps_z, eps_x, tz, tx), 3, 6, 2, 2)
    r0 = np.linalg.norm(pts, axis=1)
    for ez, ex, moves in ((eps_z, eps_x, True), (0.15, 0.15, False)):
        q = np.asarray(exact.period_map(pts, Protocol(ez, ex, tz, tx), 10))
        bulk = np.asarray(shells.in_bulk_zone(q, r0, ez)) & ~np.asarray(
            model.in_layer(q, "z", max(ez, ex)))
        dr = np.abs(np.linalg.norm(q, axis=1) - r0)[bulk]
        if moves:
            assert np.median(dr) > 1e-2
        else:
            assert dr.max() < 1e-12


@pytest.mark.slow
def test_symmetric_limit_matches_volume_averaged_shells():
    """eps_z = eps_x: the volume I(n) equals the shells' I(n) averaged by volume within the
    noise of the measure (~1/M^2 per shell)."""
    s = volume.symmetric_limit_check(Protocol.symmetric(0.15, 180 * DEG, 180 * DEG), periods=30,
                                     K=4, N=14, M=3)
    assert s.I_volume[0] == pytest.approx(1.0)
    assert s.max_abs_diff < 0.02
    assert abs(s.fit_volume.bias - s.fit_shell_mean.bias) < 0.02


def test_input_checks():
    with pytest.raises(ValueError, match="eps_x"):
        volume.seed_volume_tracers(Protocol(0.15, 1.2, 1.0, 1.0))
    with pytest.raises(ValueError, match="must be a tumbler_ode.Protocol"):
        volume.seed_volume_tracers(0.15)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="must be a tumbler_ode.Protocol"):
        volume.volume_intensity(np.zeros((1, 3)), [True], 0.15)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="eps_z"):
        volume.sampling_eps(Protocol(np.array([0.1, 0.2]), 0.1, 1.0, 1.0))
    with pytest.raises(ValueError):
        volume.seed_volume_tracers(Protocol(0.15, 0.05, 1.0, 1.0), K=0)
    with pytest.raises(ValueError):
        volume.intensity_curve_volume(Protocol(0.15, 0.05, -1.0, 1.0), 5)
