import os
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

# the validation suite (outside the package): its scripts and tests `import harness`
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

# the command line's persistent compilation cache: one fresh folder per test session, shared
# by the session's CLI subprocesses (a program compiled by one is read by the next), never
# the user's own cache folder
if "TUMBLER_ODE_COMPILE_CACHE" not in os.environ:
    import atexit
    import shutil
    import tempfile

    _cache = tempfile.mkdtemp(prefix="tumbler_ode_test_jax_cache_")
    os.environ["TUMBLER_ODE_COMPILE_CACHE"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)

import tumbler_ode  # noqa: E402,F401  (enables float64 before any test builds arrays)
