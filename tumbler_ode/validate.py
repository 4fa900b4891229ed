"""TEMPORARY: the validation harness moved to the repository's `validation/harness.py`
(outside the installed package; issue 12 item 7). This module re-exports it, found next to
the package in a source checkout, only until the last scripts (`validation/val_paper.py`,
`validation/fig_dynamics.py`) import `harness` themselves; it is then deleted.
Use `tumbler-ode validate --suite DIR` or `import harness` with `validation/` on `sys.path`.
"""

from __future__ import annotations

from pathlib import Path

from tumbler_ode.cli.validate import load_harness

_h = load_harness(Path(__file__).resolve().parents[1] / "validation")
globals().update({k: v for k, v in vars(_h).items() if not k.startswith("__")})
__all__ = list(_h.__all__)
