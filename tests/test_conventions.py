"""Convention variants of the intensity of segregation (`tumbler_ode.analysis.conventions`).

The variant kernel must reduce to the project's convention exactly (bitwise equal to
`mixing.intensity_curve`), conserve tracers under every binning, and give the values that
the geometry of each binning implies at n = 0.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from tumbler_ode.analysis import conventions as C
from tumbler_ode.analysis import mixing
from tumbler_ode.core import shells
from tumbler_ode.core.protocol import Protocol

PROTO = Protocol.from_degrees(0.15, 0.15, 55.0, 105.0)
RBAR = 0.6
PERIODS = 12
ALL = tuple(C.STUDY_VARIANTS.values())


@pytest.fixture(scope="module")
def every_variant():
    return C.curves(RBAR, PROTO, PERIODS, ALL, per_rotation=(0,))


def test_paper_binning_is_bitwise_the_project_kernel():
    ref = mixing.intensity_curve(RBAR, PROTO, PERIODS)
    I, L, mid = C.curves(RBAR, PROTO, PERIODS)
    assert np.array_equal(I[0], ref.I)
    assert np.array_equal(L[0], ref.left_out)
    assert mid.shape == (0, PERIODS)


def test_paper_binning_among_others_is_still_bitwise(every_variant):
    """Evaluating other binnings (and the mid-period sample) on the same tracers changes
    nothing in the paper's column."""
    ref = mixing.intensity_curve(RBAR, PROTO, PERIODS)
    I, L, _ = every_variant
    assert np.array_equal(I[0], ref.I)
    assert np.array_equal(L[0], ref.left_out)


def test_other_N_are_the_paper_runs_of_that_N(every_variant):
    """The 140 x 140 tracer grid is the seeding of N = 10, M = 14 and of N = 20, M = 7, so the
    N variants are `mixing.intensity_curve` with that N and M (to rounding of the kernel)."""
    I, _, _ = every_variant
    names = list(C.STUDY_VARIANTS)
    for N, M in ((10, 14), (20, 7)):
        a, _ = shells.seed_tracers(RBAR, 0.15, N, M)
        b, _ = shells.seed_tracers(RBAR, 0.15, C.SEED_N, C.SEED_M)
        assert np.array_equal(np.asarray(a), np.asarray(b))
        ref = mixing.intensity_curve(RBAR, PROTO, PERIODS, N=N, M=M)
        k = names.index(f"bins N = {N} (M = {M})")
        np.testing.assert_array_equal(I[k], ref.I)


def test_tracers_are_conserved_under_every_binning():
    """Counts over the bins plus the left-out tracers are all 19,600 tracers, for every
    binning, on tracers of a few periods."""
    pts, gray = shells.seed_tracers(RBAR, 0.15, C.SEED_N, C.SEED_M)
    from tumbler_ode.core import exact

    p = exact.period_map(np.asarray(pts), PROTO, 3)
    x, y, z = (jnp.asarray(p[:, i]) for i in range(3))
    for b in ALL:
        idx = C.bin_index(x, y, z, RBAR, 0.15, b)
        n, g, left = C._counts(idx, gray, b.N)
        assert float(jnp.sum(n) + left) == 19600.0, b
        assert float(left) == float(jnp.sum(idx < 0)), b
        assert float(jnp.sum(g) + jnp.sum(gray & (idx < 0))) == float(np.sum(gray)), b
        assert float(jnp.min(n)) >= 0.0 and float(jnp.max(g - n)) <= 0.0
        if b.layer == "top":
            assert float(left) == 0.0, b


def test_layer_count_matches_the_project_where_the_layer_is_out(every_variant):
    I, L, _ = every_variant
    for k, b in enumerate(ALL):
        if b.layer == "out" and b.pole == "y" and b.cap == "bulk":
            np.testing.assert_array_equal(L[k], L[0])
        if b.layer == "top":
            assert (L[k] == 0).all()
    assert L[0, 0] == 0 and (L[0, 1:] > 0).all()


def test_initial_intensity_of_each_binning(every_variant):
    """A half/half split along a bin boundary gives I(0) = 1: x >= 0 with every pole (x = 0
    is a longitude edge about y and z and the middle latitude edge about x, N even); the
    plane z = 0 is no edge of the N = 14 longitude bins (pi/2 is not a multiple of
    2 pi / 14), so I(0) < 1 there."""
    I, _, _ = every_variant
    for k, b in enumerate(ALL):
        if b.gray == "x":
            assert I[k, 0] == pytest.approx(1.0, abs=1e-12), b
        else:
            assert 0.5 < I[k, 0] < 1.0, b
    assert np.isfinite(I).all()


def test_sphere_bins_of_the_empty_cap_hold_no_tracer():
    """With bins over the whole sphere the bins above the bulk zone (y > y_c) are empty, and
    the layer tracers sit just above y_c (the cap surface is below y = 0)."""
    pts, gray = shells.seed_tracers(RBAR, 0.15, C.SEED_N, C.SEED_M)
    b = C.Binning(cap="sphere")
    idx = C.bin_index(pts[:, 0], pts[:, 1], pts[:, 2], RBAR, 0.15, b)
    n, _, _ = C._counts(idx, gray, b.N)
    rows = np.asarray(n).reshape(b.N, b.N).sum(axis=1)
    yc = float(shells.y_c(RBAR, 0.15))
    top_row = int(np.floor((yc + RBAR) / (2 * RBAR) * b.N))
    assert (rows[top_row + 1:] == 0).all() and rows[: top_row + 1].sum() == 19600


def test_per_rotation_sampling_after_the_first_rotation(every_variant):
    """The mid-period sample is the paper's I of the tracers after the z-rotation alone."""
    _, _, mid = every_variant
    from tumbler_ode.core import exact

    pts, gray = shells.seed_tracers(RBAR, 0.15, C.SEED_N, C.SEED_M)
    half = Protocol(PROTO.eps_z, PROTO.eps_x, PROTO.theta_z, 0.0)
    p = exact.period_map(np.asarray(pts), half, 1)
    ref = mixing.intensity(jnp.asarray(p), gray, RBAR, 0.15, 14)
    assert mid.shape == (1, PERIODS)
    assert abs(mid[0, 0] - float(ref)) < 1e-3  # one rotation by theta_x = 0 rounds only


def test_bad_binnings_are_refused():
    with pytest.raises(ValueError, match="pole"):
        C.Binning(pole="w")
    with pytest.raises(ValueError, match="pole 'z'"):
        C.Binning(pole="z", layer="top")
    with pytest.raises(ValueError, match="latitude 'angle'"):
        C.Binning(latitude="angle", cap="sphere")
    with pytest.raises(ValueError, match="N must be"):
        C.Binning(N=0)
    with pytest.raises(ValueError, match="per_rotation"):
        C.curves(RBAR, PROTO, 2, (C.PAPER,), per_rotation=(3,))


def test_free_amplitude_fit_recovers_its_model():
    """On the model itself the free-amplitude form recovers (tau, bias, A); on a curve whose
    first sample is off the model it fits the rest better than the tied form."""
    n = np.arange(201)
    c = 0.8 * np.exp(-n / 12.0) + 0.05
    tau, bias, A = C.fit_free_amplitude(c[None, :])[0]
    assert abs(tau - 12.0) < 1e-4 and abs(bias - 0.05) < 1e-6 and abs(A - 0.8) < 1e-6
    c[0] = 1.0
    tau, bias, A = C.fit_free_amplitude(c[None, :])[0]
    tied = mixing.fit_tau_bias(c)
    sse_free = np.sum((A * np.exp(-n / tau) + bias - c) ** 2)
    sse_tied = np.sum((mixing.tau_bias_model(n, 1.0, tied.tau, tied.bias) - c) ** 2)
    assert sse_free < sse_tied
