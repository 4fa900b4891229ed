"""JAX's persistent compilation cache for the command line (and for users who ask).

Compiling one diffrax solver takes 10-30 s on a laptop, and every new process pays it
again: without a cache, each `tumbler-ode run` of the same scene recompiles everything.
JAX can keep compiled executables on disk, keyed by the program, the XLA flags, the
backend and the jax/jaxlib versions; a later process with the same key loads the
executable instead of compiling it. A loaded executable *is* the compiled program, so
results are bitwise identical with and without the cache.

- The command line turns the cache on (`tumbler-ode --no-compile-cache ...` turns it off),
  in the user's cache directory (`platformdirs.user_cache_dir("tumbler_ode")/jax`, else
  `$XDG_CACHE_HOME` or `~/.cache`), or in `$TUMBLER_ODE_COMPILE_CACHE` when that names a
  folder; `TUMBLER_ODE_COMPILE_CACHE=0` (or `off`) turns it off everywhere.
- The library turns it on at import only when `$TUMBLER_ODE_COMPILE_CACHE` names a folder
  (an explicit opt-in: CI and the test suite share one folder between processes that way);
  otherwise call `enable()` in a notebook or script.
- `tumbler-ode validate` turns it off, so that the compile times in its report are
  compile times, not cache reads.
- `stats()` counts what happened in this process: executables compiled, cache hits and
  misses, and the seconds spent compiling.

Entries are only written for programs that took at least `MIN_COMPILE_S` to compile
(smaller ones are cheaper to compile than to look up).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["ENV", "MIN_COMPILE_S", "default_dir", "directory", "disable", "enable",
           "requested_by_environment", "stats"]

#: The environment variable: a folder (use it), `0`/`off`/`false`/`no` (no cache).
ENV = "TUMBLER_ODE_COMPILE_CACHE"

#: Programs that compile faster than this are not written to the cache (seconds).
MIN_COMPILE_S = 0.0

_OFF = ("0", "off", "false", "no")
_STATE: dict = {"dir": None, "listening": False, "hits": 0, "misses": 0, "requests": 0,
                "compiles": 0, "compile_s": 0.0, "saved_s": 0.0}


def default_dir() -> Path:
    """The folder the command line uses: `$TUMBLER_ODE_COMPILE_CACHE` if it names one,
    else `<user cache dir>/tumbler_ode/jax`."""
    env = os.environ.get(ENV, "").strip()
    if env and env.lower() not in _OFF:
        return Path(env).expanduser()
    try:
        import platformdirs

        base = Path(platformdirs.user_cache_dir("tumbler_ode"))
    except ImportError:  # pragma: no cover - platformdirs is almost always there
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "tumbler_ode"
    return base / "jax"


def requested_by_environment() -> bool:
    """Whether `$TUMBLER_ODE_COMPILE_CACHE` names a folder (not empty, not `0`/`off`)."""
    env = os.environ.get(ENV, "").strip()
    return bool(env) and env.lower() not in _OFF


def _env_off() -> bool:
    return os.environ.get(ENV, "").strip().lower() in _OFF


def _listen() -> None:
    if _STATE["listening"]:
        return
    from jax import monitoring

    def on_event(event, **kw):
        key = {"/jax/compilation_cache/cache_hits": "hits",
               "/jax/compilation_cache/cache_misses": "misses",
               "/jax/compilation_cache/compile_requests_use_cache": "requests"}.get(event)
        if key:
            _STATE[key] += 1

    def on_duration(event, duration_secs, **kw):  # JAX passes both positionally
        if event == "/jax/core/compile/backend_compile_duration":
            _STATE["compiles"] += 1
            _STATE["compile_s"] += float(duration_secs)
        elif event == "/jax/compilation_cache/compile_time_saved_sec":
            _STATE["saved_s"] += float(duration_secs)

    monitoring.register_event_listener(on_event)
    monitoring.register_event_duration_secs_listener(on_duration)
    _STATE["listening"] = True


def enable(path: str | os.PathLike | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache in `path` (default `default_dir()`).

    Call it before the first compilation of the process. Does nothing and returns `None`
    when `$TUMBLER_ODE_COMPILE_CACHE` is `0`/`off`; returns the folder otherwise. A
    folder that cannot be created raises `OSError` naming it.
    """
    _listen()
    if _env_off():
        disable()
        return None
    import jax

    d = Path(path).expanduser() if path is not None else default_dir()
    d.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_enable_compilation_cache", True)
    _STATE["dir"] = d
    _one_line_warnings()
    return d


#: The beginnings of JAX's warnings about a cache entry it could not read or write (the
#: program is then compiled as without a cache: results are unaffected).
_CACHE_WARNINGS = ("Error reading persistent compilation cache entry",
                   "Error writing persistent compilation cache entry")


def _one_line_warnings() -> None:
    """Show JAX's warnings about unreadable (corrupted) or unwritable cache entries as one
    line per process on stderr, instead of a multi-line warning per entry."""
    import sys
    import warnings

    if _STATE.get("warn_hooked"):
        return
    prev = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        text = str(message)
        if not text.startswith(_CACHE_WARNINGS):
            return prev(message, category, filename, lineno, file, line)
        _STATE["cache_errors"] = _STATE.get("cache_errors", 0) + 1
        if _STATE["cache_errors"] == 1:
            what = "read" if text.startswith(_CACHE_WARNINGS[0]) else "written"
            why = " ".join(text.split(": ", 1)[-1].split())[:160]
            print(f"tumbler-ode: warning: a compile-cache entry could not be {what} "
                  f"({why}); compiled instead (results are unaffected)", file=sys.stderr)
        return None

    warnings.showwarning = show
    _STATE["warn_hooked"] = True


def disable() -> None:
    """Turn the persistent compilation cache off for this process (compiles stay
    counted by `stats()`)."""
    _listen()
    import jax

    jax.config.update("jax_enable_compilation_cache", False)
    _STATE["dir"] = None
    return None


def directory() -> Path | None:
    """The cache folder in use in this process, or `None`."""
    return _STATE["dir"]


def stats() -> dict:
    """What the compiler did in this process since the first `enable()`/`disable()`:
    `compiles` (XLA compilations or cache loads timed by JAX), `compile_s` (their seconds),
    `hits`, `misses`, `saved_s` (compile seconds the hits saved), `dir`."""
    out = {k: _STATE[k] for k in ("compiles", "compile_s", "hits", "misses", "saved_s")}
    out["dir"] = None if _STATE["dir"] is None else str(_STATE["dir"])
    return out
