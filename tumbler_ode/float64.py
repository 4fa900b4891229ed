"""float64 in JAX for every computation of the package, without importing JAX eagerly.

`import tumbler_ode` must enable `jax_enable_x64` before any JAX computation, but must not
import JAX itself (half a second to several seconds: the command line's `--help` needs
none of it). No JAX computation can start before `jax` is imported, so the package
configures JAX at the end of JAX's own import: a one-shot finder on `sys.meta_path`
finds `jax` through the other finders and runs `configure(jax)` right after the module has
executed. If JAX is already imported, `configure` runs at once. `configure` also turns on
the persistent compilation cache as `compilation_cache.enable()` or
`$TUMBLER_ODE_COMPILE_CACHE` asked before JAX was imported (`compilation_cache.on_jax_import`).
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys
from types import ModuleType

from tumbler_ode import compilation_cache


def configure(jax: ModuleType) -> None:
    """Enable float64 (and, if `$TUMBLER_ODE_COMPILE_CACHE` asks, the compilation cache)."""
    jax.config.update("jax_enable_x64", True)
    compilation_cache.on_jax_import()


class _ConfigureAfterImport(importlib.abc.MetaPathFinder):
    """Finds `jax` with the other finders and wraps its loader so that `configure` runs
    when the module has executed; removes itself on first use."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname != "jax":
            return None
        if self in sys.meta_path:
            sys.meta_path.remove(self)
        spec = importlib.machinery.PathFinder.find_spec(fullname, path, target)
        if spec is None:
            for finder in sys.meta_path:
                find = getattr(finder, "find_spec", None)
                spec = find(fullname, path, target) if find is not None else None
                if spec is not None:
                    break
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        run = spec.loader.exec_module

        def exec_module(module):
            run(module)
            configure(module)

        spec.loader.exec_module = exec_module  # type: ignore[method-assign]  # this spec's loader only
        return spec


def enable_when_jax_is_imported() -> None:
    """`configure(jax)` now if JAX is imported, else right after it is."""
    jax = sys.modules.get("jax")
    if jax is not None:
        configure(jax)
    elif not any(isinstance(f, _ConfigureAfterImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _ConfigureAfterImport())
