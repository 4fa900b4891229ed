"""The pieces of `validation/val_paper.py` that decide verdicts and format numbers, on small
synthetic inputs (the whole script in quick mode: `tests/test_validation.py -m slow`)."""

from __future__ import annotations

import harness as V  # validation/ is on sys.path (tests/conftest.py)
import numpy as np
import pytest
from scipy import stats

P = V.load_script("val_paper")


def test_one_rounding_rule_for_fractions_and_percentiles():
    assert P._share(np.arange(400) < 342) == "0.855 (342/400)"
    assert [P._nth(p) for p in (1, 2, 3, 11, 12, 13, 21, 82, 98, 100)] == [
        "1st", "2nd", "3rd", "11th", "12th", "13th", "21st", "82nd", "98th", "100th"]


def test_spearman_is_scipys_with_tied_ranks():
    a = np.array([5, 5, 30, 30, 55, 80, 80, 80])
    b = np.array([0.2, 0.4, 0.3, 0.9, 0.5, 0.9, 0.1, 0.9])
    r = stats.spearmanr(a, b)
    assert P._spearman(a, b) == pytest.approx((r.statistic, r.pvalue), rel=1e-12)
    # ranks broken by position (the old rule) give another value on these ties
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    assert abs(np.corrcoef(ra, rb)[0, 1] - r.statistic) > 1e-3


def test_fixed_bias_fit_recovers_its_curve_and_loses_to_the_true_bias():
    n = np.arange(201)
    I = 0.4 * np.exp(-n / 30.0) + 0.6
    tau, r2 = P.fixed_bias_fit(I, 0.6)
    assert tau == pytest.approx(30.0, rel=1e-6) and r2 == pytest.approx(1.0, abs=1e-9)
    tau_w, r2_w = P.fixed_bias_fit(I, 0.15)
    assert r2_w < 0.9 and tau_w > 30.0


def _table(tau05, bias05, n=40):
    """A synthetic study: eps 0.15 runs with tau 5, bias 0.05; eps 0.05 runs with the given
    values; angles and shells on the paper's grid."""
    rng = np.random.default_rng(0)
    cols = {k: [] for k in ("eps", "theta_z_deg", "theta_x_deg", "rbar", "tau", "bias",
                            "I_final", "left_out_mean")}
    for e, t, b in ((0.15, 5.0, 0.05), (0.05, tau05, bias05)):
        for a in (5, 30, 180, 355):
            for x in (5, 30, 180):
                for r in np.linspace(e + 0.1, 0.95, 10):
                    cols["eps"].append(e)
                    cols["theta_z_deg"].append(a)
                    cols["theta_x_deg"].append(x)
                    cols["rbar"].append(r)
                    cols["tau"].append(t * (1 + 0.1 * rng.random()) * (1 + r))
                    cols["bias"].append(b * (1 + 0.1 * rng.random()) * (1 + r))
                    cols["I_final"].append(b)
                    cols["left_out_mean"].append(e)
    return {k: np.array(v, dtype=float) for k, v in cols.items()}


@pytest.mark.parametrize("tau05, bias05, worse", [(9.0, 0.02, False), (9.0, 0.09, True),
                                                   (3.0, 0.09, False)])
def test_thinner_layer_verdict_needs_both_measures(tau05, bias05, worse):
    rows = {r[0]: r for r in P.study_claims(_table(tau05, bias05))}
    row = rows["thinner layer worse"]
    assert row[4] is worse
    assert "depends on the measure" in row[3]


def test_a_threshold_moves_a_verdict_and_is_reported_soft():
    S = _table(9.0, 0.02)
    # the Rbar trend is perfect in the synthetic table: firm at every rho tried
    for v in (0.6, 0.8, 0.9):
        assert {r[0]: r[4] for r in P.study_claims(S, th={"rho_trend": v})}["Rbar trend 0.05"]
    # 'most mix well' needs tau < 20: the eps 0.05 runs (tau 9 to 20) pass at 20, fail at 10
    by = {v: {r[0]: r[4] for r in P.study_claims(S, th={"mix_tau": v})} for v in (10.0, 20.0)}
    assert by[20.0]["most mix well 0.05"] and not by[10.0]["most mix well 0.05"]
    soft = {k: s for k, _, _, _, _, s in P.threshold_rows(S)}
    assert soft["mix_tau"] and not soft["rho_trend"]


def test_off_grid_text_names_the_cases_off_the_study_grid():
    txt = P.off_grid_text()
    assert "Fig. 2(b): theta_z 45, theta_x 65" in txt
    assert "Fig. 6(a): theta_z 85, theta_x 85" in txt
    assert "Fig. 2(a): Rbar 0.9 (nearest shell 0.872)" in txt
