"""Installing the package beside another in-range release of jax keeps that release
(issue 14): `validation/check_install.py` builds a fresh virtual environment, installs an
in-range jax/jaxlib other than the pinned one, then `pip install`s the package without the
constraints file, and runs an exact check with that jax.

The real install is `slow` (a fresh venv and ~150 MB of wheels; several minutes) and needs the
package index: it is skipped, saying so, when `pip index versions jax` cannot reach it.
"""

from __future__ import annotations

import check_install as CI  # validation/ is on sys.path (tests/conftest.py)
import pytest
from helpers import GROUP_ATOL
from packaging.specifiers import SpecifierSet


def test_stored_reference_is_the_mpmath_value():
    """The known value the install check compares with is the 50-digit mpmath result
    (`tumbler_ode.core.mpref`), rounded to float64."""
    assert CI._verify_reference() == 0.0


def test_pinned_versions_lie_in_the_declared_ranges():
    for name in ("jax", "jaxlib", "diffrax", "equinox"):
        spec = SpecifierSet(CI._spec(name))
        assert spec.contains(CI._pinned(name)), (name, str(spec), CI._pinned(name))


@pytest.mark.slow
def test_install_beside_another_in_range_jax_keeps_it(tmp_path):
    try:
        alt = CI.in_range_alternatives()
    except CI.RegistryUnreachable as e:
        pytest.skip(f"package index unreachable, no install test possible: {e}")
    if not alt["others"]:
        pytest.skip(f"the index has no in-range jax other than the pinned {alt['pinned']} "
                    f"(range {alt['spec']}): nothing to install beside")
    v = alt["others"][0]
    res = CI.run("full", tmp_path, jax_versions=[v])
    assert (tmp_path / "install_check.json").is_file()
    c = res["checks"][0]
    assert c["jax_before"] == c["jax_after"] == v, c
    assert c["jaxlib_before"] == c["jaxlib_after"] == v, c
    assert not {"jax", "jaxlib"} & (set(c["changed"]) | set(c["removed"])), c
    assert not [p for p in c["pip_uninstalled"] if p.lower().startswith("jax")], c
    assert c["dry_run_keeps_jax"], c["dry_run_would_install"]
    assert c["pip_check"]["rc"] == 0, c["pip_check"]
    probe = c["probe"]
    assert probe["jax"] == v and probe["jaxlib"] == v and probe["x64"], probe
    assert probe["max_abs_err_vs_mpmath"] <= GROUP_ATOL, probe
    assert probe["fixed_point_residual"] <= GROUP_ATOL, probe
    # the check means something: with nothing installed, pip resolves to another release
    assert res["fresh_env_resolves_to"]["jax"] != v, res["fresh_env_resolves_to"]
    assert res["passed"]
