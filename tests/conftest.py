import os
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

# the validation suite (outside the package): its scripts and tests `import harness`
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

import tumbler_ode  # noqa: E402,F401  (enables float64 before any test builds arrays)
