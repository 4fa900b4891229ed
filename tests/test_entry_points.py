"""The same run gives bitwise-identical I(n) through every entry point.

The API (`mixing.intensity_curve`, with and without a progress bar), the CLI (`mix`, with
and without progress, `--curve` CSV at full precision), a scene (`intensity.csv`) and the
study store all advance the tracers through one compiled kernel
(`mixing.intensity_curve_unchecked`, calls of `mixing.CHUNK` periods) and convert degrees
to radians in one place (`Protocol.from_degrees`), so their I(n) agree to the last bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from tumbler_ode import Protocol, cli, scenes
from tumbler_ode.analysis import mixing
from tumbler_ode.study import run as study

# a chaotic case (small differences in rounding would be amplified to O(1e-3) in I(n)),
# more periods than one kernel call (CHUNK), and a shorter last call
EPS, TZ, TX, RBAR, N, M = 0.15, 30.0, 55.0, 0.6, 4, 3
PERIODS = mixing.CHUNK + 7


@pytest.fixture(scope="module")
def api_curve():
    return mixing.intensity_curve(RBAR, Protocol.symmetric_deg(EPS, TZ, TX), PERIODS, N=N, M=M)


def _csv(path):
    return np.loadtxt(path, delimiter=",", skiprows=1)[:, 1]


def test_api_with_and_without_progress(api_curve):
    p = Protocol.symmetric_deg(EPS, TZ, TX)
    with_bar = mixing.intensity_curve(RBAR, p, PERIODS, N=N, M=M, progress=True)
    np.testing.assert_array_equal(with_bar.I, api_curve.I)
    np.testing.assert_array_equal(with_bar.left_out, api_curve.left_out)
    # the batch path loops the same kernel
    I, _ = mixing.intensity_curve_batch(np.array([RBAR]), p, PERIODS, N=N, M=M)
    np.testing.assert_array_equal(I[0], api_curve.I)


@pytest.mark.parametrize("progress", ["--progress", "--no-progress"])
def test_cli_mix(api_curve, tmp_path, progress):
    out = tmp_path / "curve.csv"
    rc = cli.main(["mix", "--theta-z-deg", str(TZ), "--theta-x-deg", str(TX), "--rbar",
                   str(RBAR), "--eps", str(EPS), "--periods", str(PERIODS), "--N", str(N),
                   "--M", str(M), "--no-plot", "--curve", str(out), progress])
    assert rc == 0
    np.testing.assert_array_equal(_csv(out), api_curve.I)


def test_scene(api_curve, tmp_path):
    raw = {"name": "same", "tumbler": {"eps": EPS},
           "protocol": {"theta_z_deg": TZ, "theta_x_deg": TX, "periods": PERIODS},
           "tracers": {"kind": "shell", "rbar": RBAR, "N": N, "M": M},
           "method": {"kind": "exact"},
           "outputs": {"intensity": {"fit": False, "plot": False}}}
    res = scenes.run_scene(scenes.parse_scene(raw), tmp_path)
    np.testing.assert_array_equal(_csv(res.directory / "intensity.csv"), api_curve.I)


def test_study_store(api_curve, tmp_path):
    params = study.study_params(eps=[EPS], theta_z_deg=[TZ], theta_x_deg=[TX], rbar=[RBAR],
                                periods=PERIODS, N=N, M=M)
    study.run_study(tmp_path / "s.zarr", params, scheduler="none", progress=False)
    ds = study.load_study(tmp_path / "s.zarr")
    stored = np.asarray(ds["I"]).reshape(-1, PERIODS + 1)[0]
    np.testing.assert_array_equal(stored, api_curve.I)
