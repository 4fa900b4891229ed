"""The performance table of validation/README.md is the one generated from the committed
benchmark JSON (`validation/perf_table.py`): no hand-edited number, every row a ratio to a
baseline measured in the same run."""

from __future__ import annotations

import importlib.util
from pathlib import Path

VALIDATION = Path(__file__).resolve().parents[1] / "validation"


def _perf_table():
    spec = importlib.util.spec_from_file_location("perf_table", VALIDATION / "perf_table.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_readme_holds_the_generated_table():
    pt = _perf_table()
    readme = (VALIDATION / "README.md").read_text()
    assert pt.BEGIN in readme and pt.END in readme
    committed = readme.split(pt.BEGIN, 1)[1].split(pt.END, 1)[0].strip()
    assert committed == pt.table().strip(), "rerun: python validation/perf_table.py --write"


def test_every_row_is_a_ratio_to_a_same_run_baseline():
    rows = [r for r in _perf_table().table().splitlines()[2:] if r.startswith("|")]
    measures = " ".join(rows)
    for what in ("exact map, fast math, structure of arrays", "fast math against libm",
                 "study,", "study kernel", "Tsit5 with events, rtol 1e-08",
                 "Tsit5 with events, rtol 1e-12", "compilation cache warm"):
        assert what in measures, what
    for r in rows:
        cells = [c.strip() for c in r.strip("|").split("|")]
        assert len(cells) == 6, r
        ratio = cells[3].split("x")[0]
        assert float(ratio) > 0, r
        assert cells[5].startswith("`") and cells[5].endswith(".json`"), r
