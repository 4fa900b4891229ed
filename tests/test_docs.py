"""The repository stands on its own: no tracked file points outside it.

The model's reference is `docs/MODEL.md`. A pointer to a folder outside the repository (the
workspace's shared folder, where the project's background notes were kept) would leave a
fresh clone with dangling references, so every tracked text file is checked for one.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Written in two parts so that this file does not match itself.
FORBIDDEN = "shared" + "/"


def _tracked_files() -> list[Path]:
    if shutil.which("git") is None:
        pytest.skip("git is not available")
    r = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=False)
    if r.returncode != 0:
        pytest.skip("not a git checkout")
    return [ROOT / p for p in r.stdout.decode().split("\0") if p]


def _text(path: Path) -> str | None:
    """The file's text, or `None` for binary files (a NUL byte) and missing ones."""
    try:
        data = path.read_bytes()
    except (FileNotFoundError, IsADirectoryError):
        return None  # deleted in the working tree, or a submodule
    if b"\0" in data:
        return None
    return data.decode("utf-8", errors="replace")


def test_no_reference_to_the_shared_folder():
    hits = []
    for path in _tracked_files():
        text = _text(path)
        if text is None:
            continue
        for i, line in enumerate(text.splitlines(), 1):
            if FORBIDDEN in line:
                hits.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()[:100]}")
    assert not hits, "references outside the repository:\n" + "\n".join(hits)


def test_model_reference_exists_with_its_figure():
    model = ROOT / "docs" / "MODEL.md"
    text = model.read_text()
    assert (ROOT / "docs" / "figures" / "model_orbits.png").is_file()
    assert "figures/model_orbits.png" in text
    for heading in ("## Regions and the boundary rule", "## Singular and degenerate places",
                    "## Jacobian determinants", "## The paper's study"):
        assert heading in text, heading


def _readme_test_command() -> str:
    text = (ROOT / "README.md").read_text()
    cmds = [ln for ln in text.splitlines() if ln.startswith('pip install -e ".[all]"')]
    assert len(cmds) == 1, cmds
    return cmds[0]


def test_readme_test_command_is_the_ci_command():
    """`.ci/run` runs the README's test command verbatim (its marked block), with the
    tested versions (`-c constraints.txt`) and the strict documentation build."""
    cmd = _readme_test_command()
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    start = next(i for i, ln in enumerate(ci) if "README test command" in ln)
    block = ci[start + 1]
    assert block.rstrip(" \\") == cmd
    assert "-c constraints.txt" in cmd and "mkdocs build --strict" in cmd


def test_constraints_pin_the_ranges_of_pyproject():
    """Every package in `constraints.txt` is pinned exactly, and the pinned versions of the
    direct dependencies lie in `pyproject.toml`'s ranges (so the tested set is installable
    as the package declares it)."""
    tomllib = pytest.importorskip("tomllib")
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    pins = {}
    for ln in (ROOT / "constraints.txt").read_text().splitlines():
        ln = ln.strip()
        if not ln or ln.startswith("#"):
            continue
        name, sep, version = ln.partition("==")
        assert sep and version, f"not an exact pin: {ln!r}"
        pins[canonicalize_name(name)] = version
    proj = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(proj["dependencies"])
    for items in proj["optional-dependencies"].values():
        reqs += [r for r in items if not r.startswith("tumbler_ode[")]
    for r in map(Requirement, reqs):
        name = canonicalize_name(r.name)
        assert name in pins, f"{r.name} is not in constraints.txt"
        assert r.specifier.contains(pins[name], prereleases=True), (r, pins[name])
    for exact in ("jax", "jaxlib", "diffrax", "equinox", "optimistix", "lineax"):
        spec = next(str(Requirement(x).specifier) for x in proj["dependencies"]
                    if canonicalize_name(Requirement(x).name) == exact)
        assert "==" not in spec, f"{exact} is pinned exactly in pyproject.toml: {spec}"


def test_site_pages_exist():
    """Every page in mkdocs.yml's nav exists, in docs/ or among the validation files
    that docs/hooks.py publishes (the strict build checks links; this checks the nav
    without building)."""
    yaml = pytest.importorskip("yaml")

    class _Loader(yaml.SafeLoader):
        pass

    _Loader.add_multi_constructor("tag:yaml.org,2002:python/", lambda *a: None)
    cfg = yaml.load((ROOT / "mkdocs.yml").read_text(), Loader=_Loader)

    def pages(nav):
        for item in nav:
            for v in item.values() if isinstance(item, dict) else [item]:
                if isinstance(v, list):
                    yield from pages(v)
                else:
                    yield v

    for page in pages(cfg["nav"]):
        assert (ROOT / "docs" / page).is_file() or (ROOT / page).is_file(), page


def test_readme_python_example_runs_with_the_current_api(capsys):
    """The README's "Ten lines of Python" (also the site's quick start) runs as printed and
    prints what its comments say: diffrax within 1e-9 of the closed form, every point a
    success, a fit with status ok."""
    text = (ROOT / "README.md").read_text()
    block = text.split("## Ten lines of Python", 1)[1].split("```python\n", 1)[1]
    block = block.split("```", 1)[0]
    exec(compile(block, "README.md", "exec"), {})  # noqa: S102 - the README's own code
    out = capsys.readouterr().out.splitlines()
    err, success = out[0].split()
    assert float(err) < 1e-9 and success == "True"
    assert "status='ok'" in out[1]
