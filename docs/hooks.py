"""mkdocs hook: publish the committed validation results with the site.

The validation suite writes its report, tables and figures under `validation/` (outside the
docs folder), and they link to each other with relative paths. This hook adds those files
to the site under the same paths (`validation/README.md` becomes the page
`validation/`, `validation/report/report.md` the report, their PNGs next to them), so the
relative links keep working and `mkdocs build --strict` checks them like any other page.
Only tracked result files are published: Markdown pages and PNG figures.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]

#: (folder under the repository root, glob patterns) published at the same path.
PUBLISHED = [
    ("validation", ("README.md",)),
    (".", ("CHANGELOG.md",)),
    ("validation/report", ("report.md", "*.png")),
    ("validation/results", ("cases.md", "dynamics_*.md", "volume_slice.md")),
    ("validation/study", ("findings.md", "findings_p100.md", "RUN.md", "*.png")),
    ("validation/figures", ("case_*.png", "paper_*.png")),
]


def on_files(files, config):
    for folder, patterns in PUBLISHED:
        base = ROOT / folder
        for pattern in patterns:
            for path in sorted(base.glob(pattern)):
                rel = path.relative_to(ROOT).as_posix()
                if files.get_file_from_path(rel) is None:
                    files.append(File.generated(config, rel, abs_src_path=str(path)))
    return files
