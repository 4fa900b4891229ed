import os

os.environ.setdefault("MPLBACKEND", "Agg")

import tumbler_ode  # noqa: E402,F401  (enables float64 before any test builds arrays)
