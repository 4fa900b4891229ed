"""The tau-bias fit (`tumbler_ode.analysis.mixing.fit_tau_bias`) on synthetic curves."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from tumbler_ode.analysis.mixing import (
    FIT_CONDITIONS,
    FIT_SEVERITY,
    FIT_STATUSES,
    fit_statuses,
    fit_tau_bias,
    tau_bias_model,
)
from tumbler_ode.core.protocol import Protocol

ROOT = Path(__file__).resolve().parents[1]
P = 200
n = np.arange(P + 1)


def _curve(tau, bias, i0=1.0, sigma=0.0, seed=0):
    rng = np.random.default_rng(seed)
    c = tau_bias_model(n, i0, tau, bias)
    c[1:] += sigma * rng.normal(size=P)
    return c


@pytest.mark.parametrize("tau", [2.0, 7.0, 25.0, 60.0])
@pytest.mark.parametrize("bias", [0.0, 0.01, 0.15, 0.5])
def test_noiseless_recovery(tau, bias):
    f = fit_tau_bias(_curve(tau, bias))
    assert f.status == "ok", f
    np.testing.assert_allclose(f.tau, tau, rtol=1e-7)
    assert abs(f.bias - bias) < 1e-8
    assert f.r2 > 1 - 1e-12 and f.rmse < 1e-8


@pytest.mark.parametrize("tau,bias", [(3.0, 0.01), (10.0, 0.05), (40.0, 0.2), (15.0, 0.3)])
def test_noisy_recovery(tau, bias):
    sigma = 0.005  # about the sampling noise of I for 100 tracers per bin near the floor
    taus, biases, rmses = [], [], []
    for seed in range(20):
        f = fit_tau_bias(_curve(tau, bias, sigma=sigma, seed=seed))
        assert f.status == "ok", f
        assert 0.0 <= f.bias <= 1.0
        taus.append(f.tau)
        biases.append(f.bias)
        rmses.append(f.rmse)
    taus, biases = np.array(taus), np.array(biases)
    # unbiased on average, scatter at the level the noise allows
    assert abs(taus.mean() / tau - 1) < 0.03
    assert abs(biases.mean() - bias) < 2e-3
    assert taus.std() / tau < 0.08 and biases.std() < 3e-3
    # RMSE estimates the noise level (two fitted parameters)
    np.testing.assert_allclose(np.mean(rmses), sigma, rtol=0.05)


def test_no_decay_flagged():
    # tau far beyond the window: the decay is not resolved
    f = fit_tau_bias(_curve(5000.0, 0.0, sigma=0.002))
    assert f.status == "no_decay" and f.tau > P
    # a curve that does not decay at all
    f = fit_tau_bias(np.ones(P + 1) + np.r_[0, 0.002 * np.random.default_rng(3).normal(size=P)])
    assert f.status == "no_decay"
    f = fit_tau_bias(np.ones(P + 1))
    assert f.status == "no_decay" and f.bias == pytest.approx(1.0)
    # a curve that rises above I(0): bias is held at its bound I(0)
    c = np.full(P + 1, 0.8)
    c[0] = 0.5
    f = fit_tau_bias(c)
    assert f.status == "no_decay" and f.bias <= 0.5


@pytest.mark.parametrize("tau", [0.1, 0.3, 0.7])
def test_instant_decay_flagged(tau):
    f = fit_tau_bias(_curve(tau, 0.012, sigma=0.001, seed=4))
    assert f.status == "instant"
    assert f.tau < 1.0
    assert abs(f.bias - 0.012) < 1e-3  # the plateau itself is well determined


def test_invalid_and_poor_fits_flagged():
    c = _curve(10.0, 0.05)
    c[17] = np.nan
    f = fit_tau_bias(c)
    assert f.status == "invalid" and np.isnan(f.tau) and np.isnan(f.bias)
    assert fit_tau_bias(np.array([1.0, 0.5])).status == "invalid"
    assert fit_tau_bias(np.zeros(P + 1)).status == "invalid"
    # an oscillating curve is no exponential decay
    osc = 0.5 + 0.4 * np.cos(n / 6.0)
    osc[0] = 0.9
    f = fit_tau_bias(osc)
    assert f.status == "poor_fit" and f.r2 < 0.8
    with pytest.raises(ValueError):
        fit_tau_bias(np.ones((2, 3, 4)))
    with pytest.raises(ValueError):
        fit_tau_bias(c, periods=P + 5)


def test_vectorised_matches_single_and_respects_bounds():
    rng = np.random.default_rng(11)
    curves = [_curve(t, b, sigma=0.004, seed=s) for s, (t, b) in
              enumerate(zip(rng.uniform(0.5, 300, 40), rng.uniform(0, 0.6, 40), strict=True))]
    curves.append(rng.uniform(0, 1, P + 1))  # pure noise
    many = fit_tau_bias(np.array(curves))
    assert many.tau.shape == (41,)
    for i, c in enumerate(curves):
        one = fit_tau_bias(c)
        assert one.status == many.status[i]
        np.testing.assert_allclose([one.tau, one.bias, one.r2, one.rmse],
                                   [many.tau[i], many.bias[i], many.r2[i], many.rmse[i]],
                                   rtol=1e-10)
    assert set(many.status) <= set(FIT_STATUSES)
    i0 = np.array(curves)[:, 0]
    assert (many.bias >= 0).all() and (many.bias <= i0).all()
    assert (many.tau >= 0.05).all() and (many.tau <= 100 * P).all()
    ok = many.status == "ok"
    assert ok.sum() >= 25  # most of the well-posed synthetic curves are plain "ok"


def test_fit_window():
    c = _curve(8.0, 0.1)
    c[51:] = 0.9  # garbage after the window
    f = fit_tau_bias(c, periods=50)
    assert f.status == "ok"
    np.testing.assert_allclose([f.tau, f.bias], [8.0, 0.1], rtol=1e-7)


# --------------------------------------------------------------------------------------
# Tail checks: fits that say when they don't fit (issue 15, item 5)
# --------------------------------------------------------------------------------------


def test_still_decaying_flagged():
    # a resolved decay plus a slow decline the plateau misses: I falls 0.008 over the last
    # 40 periods while the fitted curve is flat there; bias is not above the tail by 0.01
    c = tau_bias_model(n, 0.8, 30.0, 0.2) - 2e-4 * n
    f = fit_tau_bias(c / c[0])
    assert f.status == "still_decaying", f
    assert f.bias - (c / c[0])[-21:].mean() < 0.01
    # the threshold is what decides: a larger decay_tol lets it pass
    assert fit_tau_bias(c / c[0], decay_tol=0.05).status == "ok"
    # a resolved exponential still falling at the end of the window is not flagged
    assert fit_tau_bias(_curve(60.0, 0.1)).status == "ok"


def test_bias_above_tail_flagged():
    c = tau_bias_model(n, 1.0, 10.0, 0.2) - 3e-4 * n  # falls 0.06 below its early plateau
    f = fit_tau_bias(c)
    assert f.status == "bias_above_tail", f
    assert f.bias - c[-21:].mean() > 0.01
    assert "still decaying" in f.message  # both checks hold here, the message says both
    assert fit_tau_bias(c, bias_tol=0.1, decay_tol=0.1).status == "ok"


@pytest.mark.parametrize("sigma", [0.002, 0.005])
def test_tail_checks_ignore_noise_on_a_plateau(sigma):
    # plateau noise at the paper's resolution and above: never flagged by the tail checks
    st = [fit_tau_bias(_curve(tau, bias, sigma=sigma, seed=s)).status
          for s in range(10) for tau, bias in ((5.0, 0.01), (20.0, 0.2), (45.0, 0.4))]
    assert not {"still_decaying", "bias_above_tail"} & set(st), st


def test_new_statuses_keep_the_store_codes():
    # integer codes in study stores are positions in FIT_STATUSES: old ones unchanged
    assert FIT_STATUSES[:6] == ("invalid", "not_converged", "no_decay", "instant", "poor_fit",
                                "ok")
    assert set(FIT_SEVERITY) == set(FIT_STATUSES)


def test_issue15_example_runs_are_flagged():
    # the two runs of issue 15 at (90, 90) deg, eps 0.05, paper resolution, 200 periods:
    # fitted bias 0.73 over I(200) = 0.708 (R^2 0.91), and 0.088 over I(200) = 0.041
    from tumbler_ode.analysis.mixing import intensity_curve_batch

    d = np.pi / 2
    I, _ = intensity_curve_batch(np.array([0.70, 0.40]), Protocol.symmetric(0.05, d, d),
                                 periods=P, N=14, M=10)
    f = fit_tau_bias(I)
    # the values quoted in the issue were computed by an earlier compiled kernel: these
    # runs are chaotic, and a change of rounding in the map grows to about 3e-3 in I(n)
    # within 200 periods (the issue measured 3.3e-3 between two kernels), so the check is
    # the flagging, with the quoted numbers to within that amount
    np.testing.assert_allclose(f.bias, [0.732, 0.088], atol=5e-3)
    np.testing.assert_allclose(I[:, -1], [0.708, 0.041], atol=5e-3)
    assert list(f.status) == ["bias_above_tail", "bias_above_tail"], f.status
    assert all("still decaying" in m for m in f.message)  # and both are still falling
    assert (f.bias > I[:, -21:].max(axis=1)).all()  # above every one of the last 21 values


def test_every_status_that_applies_is_reported():
    """A noisy curve whose tail drops below the plateau: R^2 ~ 0.43, bias above the tail and
    the data still falling. All three are reported (most severe first), the primary
    `status` is the first, and the message names the others."""
    rng = np.random.default_rng(0)
    n = np.arange(201)
    I = 0.3 + 0.7 * np.exp(-n / 3) + 0.08 * rng.normal(size=201)
    I[0] = 1.0
    I[-20:] -= 0.1
    f = fit_tau_bias(I)
    assert f.r2 < 0.8
    assert f.statuses == ("bias_above_tail", "still_decaying", "poor_fit")
    assert f.status == f.statuses[0]
    assert "poor fit" in f.message and "still decaying" in f.message
    assert f.flags == sum(1 << FIT_STATUSES.index(s) for s in f.statuses)
    assert fit_statuses(f.flags) == f.statuses
    assert fit_tau_bias(np.ones(201)).statuses == ("no_decay",)
    assert fit_tau_bias(np.r_[np.nan, I[1:]]).statuses == ("invalid",)  # only that one
    assert fit_tau_bias(_curve(20.0, 0.1)).statuses == ("ok",)


def test_statuses_of_a_batch_match_one_by_one():
    """Batched fits give each curve the statuses (and primary) of its own fit; the primary
    is always the first of `FIT_SEVERITY` that applies."""
    rng = np.random.default_rng(1)
    n = np.arange(101)
    curves = []
    for k in range(24):
        tau, bias = 10 ** rng.uniform(-1.5, 2.5), rng.uniform(0, 0.6)
        c = (1 - bias) * np.exp(-n / tau) + bias + rng.uniform(0, 0.1) * rng.normal(size=101)
        c[0] = 1.0
        if k % 3 == 0:
            c[-15:] -= rng.uniform(0, 0.2)
        curves.append(c)
    batch = fit_tau_bias(np.array(curves))
    seen = set()
    for k, c in enumerate(curves):
        one = fit_tau_bias(c)
        assert batch.statuses[k] == one.statuses
        assert batch.status[k] == one.status == one.statuses[0]
        assert list(one.statuses) == sorted(one.statuses, key=FIT_SEVERITY.index)
        seen |= set(one.statuses)
    assert len(seen) >= 3  # the sample exercises several statuses


def _doc_conditions(text: str) -> dict[str, str]:
    """`status -> condition` from the docstring's list `- `"name"`: condition`."""
    out = {}
    for m in re.finditer(r'^\s*- `"(\w+)"`: (.*?)(?=^\s*- `"|^\s*$)', text, re.M | re.S):
        out[m.group(1)] = " ".join(m.group(2).split())
    return out


def test_statuses_are_listed_identically_everywhere():
    """The statuses and the wording of when each applies are the same in
    `mixing.FIT_CONDITIONS`, `fit_tau_bias`'s docstring (the API page of the site) and
    the table of docs/MODEL.md (the model page), in the order of precedence."""
    assert tuple(FIT_CONDITIONS) == FIT_SEVERITY and set(FIT_SEVERITY) == set(FIT_STATUSES)
    doc = _doc_conditions(fit_tau_bias.__doc__)
    assert list(doc) == list(FIT_SEVERITY)
    assert doc == FIT_CONDITIONS
    model = (ROOT / "docs" / "MODEL.md").read_text()
    table = dict(re.findall(r"^\| `(\w+)` \| (.*) \|$", model, re.M))
    table = {k: v for k, v in table.items() if k in FIT_STATUSES}
    assert list(table) == list(FIT_SEVERITY)
    assert table == FIT_CONDITIONS
    readme = (ROOT / "README.md").read_text()
    assert all(f"`{s}`" in readme for s in FIT_STATUSES)
