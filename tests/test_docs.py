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
