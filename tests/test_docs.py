"""The repository stands on its own: no tracked file points outside it.

The model's reference is `docs/MODEL.md`. A pointer to a folder outside the repository (the
workspace's shared folder, where the project's background notes were kept) would leave a
fresh clone with dangling references, so every tracked text file is checked for one.
"""

from __future__ import annotations

import html as htmllib
import json
import os
import re
import shutil
import subprocess
import sys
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


# --- the documentation site cannot rot unseen -------------------------------------------

#: Pages whose text a reader follows: the site's Markdown, the README and validation's page.
DOC_PAGES = sorted((ROOT / "docs").rglob("*.md")) + [ROOT / "README.md",
                                                      ROOT / "validation" / "README.md"]
#: A path into the repository as the docs name them (`tumbler_ode/core/exact.py`, ...).
REPO_PATH = re.compile(r"\b(?:tumbler_ode|validation|tests|scenes|notebooks|docs)/"
                       r"[A-Za-z0-9_./-]*\.(?:py|toml|json|md|png|ipynb|csv)\b")


def _repo_paths_named(text: str) -> set[str]:
    return set(REPO_PATH.findall(text))


def test_repo_paths_named_in_the_docs_exist():
    """Every file path into the repository that the docs name (`tumbler_ode/...py`, a
    validation script, a scene, a notebook, a figure) exists, so a moved module cannot
    leave the docs pointing at nothing."""
    missing = []
    for page in DOC_PAGES:
        for path in sorted(_repo_paths_named(page.read_text())):
            if not (ROOT / path).exists():
                missing.append(f"{page.relative_to(ROOT)}: {path}")
    assert not missing, "paths named in the docs that do not exist:\n" + "\n".join(missing)


def test_repo_path_check_sees_a_moved_module():
    """The check above can fail: the old home of the model, which moved to `core/`, is
    found and reported missing."""
    named = _repo_paths_named("the formulas live in `tumbler_ode/model.py` (the field)")
    assert named == {"tumbler_ode/model.py"}
    assert not (ROOT / "tumbler_ode/model.py").exists()


def _readme_mkdocs_args() -> list[str]:
    """The arguments of `mkdocs build` in the README's test command."""
    tail = _readme_test_command().split("mkdocs build", 1)[1]
    return tail.split("&&", 1)[0].split()


def _mkdocs(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, check=False, timeout=600)


def test_readme_docs_build_fails_on_a_broken_link(tmp_path):
    """The README's `mkdocs build` flags turn a broken link into a failed build (a flag such
    as `-q` would hide strict mode's warnings, and the build would pass). Shown on a
    two-page site: with the broken link the build fails and names it; without, it passes."""
    pytest.importorskip("mkdocs")
    args = _readme_mkdocs_args()
    assert "--strict" in args and not {"-q", "--quiet"} & set(args), args
    (tmp_path / "docs").mkdir()
    (tmp_path / "mkdocs.yml").write_text("site_name: t\nnav:\n  - index.md\n  - b.md\n")
    (tmp_path / "docs" / "b.md").write_text("# B\n\ntext\n")
    (tmp_path / "docs" / "index.md").write_text("# A\n\nsee [B](b.md)\n")
    ok = _mkdocs(args, tmp_path)
    assert ok.returncode == 0, ok.stderr
    (tmp_path / "docs" / "index.md").write_text("# A\n\nsee [B](b.md), [C](no_such_page.md)\n")
    broken = _mkdocs(args, tmp_path)
    assert broken.returncode != 0
    assert "no_such_page.md" in broken.stderr


@pytest.mark.slow
def test_real_site_build_fails_on_a_broken_link(tmp_path):
    """The same on the real site: a copy of the repository's tracked files, one broken link
    added to the home page, built with the README's flags, fails and names the link."""
    pytest.importorskip("mkdocs")
    for path in _tracked_files():
        if path.is_file():
            dest = tmp_path / path.relative_to(ROOT)
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, dest)
    index = tmp_path / "docs" / "index.md"
    index.write_text(index.read_text() + "\nSee [the lost page](lost_page.md).\n")
    r = _mkdocs(_readme_mkdocs_args(), tmp_path)
    assert r.returncode != 0
    assert "lost_page.md" in r.stderr


def _arithmatex_formulas(text: str) -> list[tuple[str, bool]]:
    """The formulas of one page as pymdownx.arithmatex (generic mode) hands them to the
    browser: (TeX, displayed)."""
    markdown = pytest.importorskip("markdown")
    html = markdown.markdown(text, extensions=["pymdownx.superfences", "pymdownx.arithmatex"],
                             extension_configs={"pymdownx.arithmatex": {"generic": True}})
    out = []
    for m in re.finditer(r'<(span|div) class="arithmatex">(.*?)</\1>', html, re.S):
        tex = htmllib.unescape(m.group(2)).strip()
        out.append((tex[2:-2], tex.startswith("\\[")))
    return out


def test_site_serves_katex_itself():
    """The site typesets formulas with files it ships (no network at view time): every
    extra stylesheet and script in mkdocs.yml is a file under docs/, and every font that
    KaTeX's stylesheet names is there."""
    yaml = pytest.importorskip("yaml")
    cfg = yaml.load((ROOT / "mkdocs.yml").read_text(), Loader=yaml.BaseLoader)
    assert {"pymdownx.arithmatex"} <= {next(iter(e)) if isinstance(e, dict) else e
                                       for e in cfg["markdown_extensions"]}
    assets = cfg["extra_css"] + cfg["extra_javascript"]
    assert any("katex.min.js" in a for a in assets)
    for asset in assets:
        assert "//" not in asset, f"{asset} is fetched from the network"
        assert (ROOT / "docs" / asset).is_file(), asset
    css = ROOT / "docs" / "javascripts" / "katex" / "katex.min.css"
    fonts = re.findall(r"url\(([^)]+)\)", css.read_text())
    assert fonts and all((css.parent / f).is_file() for f in fonts)


def test_formulas_are_valid_katex(tmp_path):
    """Every formula of the documentation is typeset by the shipped katex.min.js without an
    error (under node; skipped where node is not installed). A broken formula, checked
    alongside, is reported, so the check can fail."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed")
    formulas = []
    for page in DOC_PAGES:
        formulas += [(str(page.relative_to(ROOT)), tex, disp)
                     for tex, disp in _arithmatex_formulas(page.read_text())]
    assert len([f for f in formulas if f[0] == "docs/MODEL.md"]) >= 15
    formulas.append(("broken", r"\frac{1}{", True))
    (tmp_path / "f.json").write_text(json.dumps(formulas))
    script = (
        "const katex = require(process.argv[1]);"
        "const fs = require('fs');"
        "for (const [page, tex, disp] of JSON.parse(fs.readFileSync(process.argv[2]))) {"
        "  try { katex.renderToString(tex, {displayMode: disp, throwOnError: true}); }"
        "  catch (e) { console.log(page + ': ' + tex.slice(0, 60)); } }")
    katex_js = ROOT / "docs" / "javascripts" / "katex" / "katex.min.js"
    r = subprocess.run([node, "-e", script, str(katex_js), str(tmp_path / "f.json")],
                       capture_output=True, text=True, check=True, timeout=120)
    bad = r.stdout.splitlines()
    assert bad == ["broken: \\frac{1}{"], bad


def test_no_empty_sections():
    """No heading of a page is directly followed by a heading of the same or a higher level
    (an empty section), nor by an included snippet, whose own headings would leave it
    empty. Fenced code (where `#` starts a comment) is skipped."""
    empty = []
    for page in DOC_PAGES:
        last = None  # (level, title) of a heading not yet followed by content
        fence = False
        for line in page.read_text().splitlines():
            if line.lstrip().startswith(("```", "~~~")):
                fence = not fence
                last = None
                continue
            if fence or not line.strip():
                continue
            m = re.match(r"(#{1,6}) (.*)", line)
            if m and last is not None and len(m.group(1)) <= last[0]:
                empty.append(f"{page.relative_to(ROOT)}: {last[1]}")
            if m:
                last = (len(m.group(1)), m.group(2))
                continue
            if line.startswith("--8<--") and last is not None:
                empty.append(f"{page.relative_to(ROOT)}: {last[1]} (only a snippet)")
            last = None
    assert not empty, "empty sections:\n" + "\n".join(empty)
