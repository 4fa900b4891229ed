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

import json
import os
import sys
import warnings
from pathlib import Path

__all__ = ["ENV", "MIN_COMPILE_S", "default_dir", "directory", "disable", "enable",
           "on_jax_import", "requested_by_environment", "stats", "record_run", "startup_line",
           "HISTORY"]

#: The environment variable: a folder (use it), `0`/`off`/`false`/`no` (no cache).
ENV = "TUMBLER_ODE_COMPILE_CACHE"

#: Programs that compile faster than this are not written to the cache (seconds).
MIN_COMPILE_S = 0.0

_OFF = ("0", "off", "false", "no")
_STATE: dict = {"dir": None, "listening": False, "pending": None, "hits": 0, "misses": 0,
                "requests": 0, "compiles": 0, "compile_s": 0.0, "saved_s": 0.0}


def default_dir() -> Path:
    """The folder the command line uses: `$TUMBLER_ODE_COMPILE_CACHE` if it names one,
    else `<user cache dir>/tumbler_ode/jax`."""
    env = os.environ.get(ENV, "").strip()
    if env and env.lower() not in _OFF:
        return Path(env).expanduser()
    try:
        # lazy: start-up: only a cache path needs it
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
    # lazy: JAX is heavy; --help and the CLI's start-up must not import it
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
    folder that cannot be created raises `OSError` naming it. If JAX is not imported yet,
    the folder is made now and JAX is configured the moment it is imported (so that a
    command's `--help` never imports JAX).
    """
    if _env_off():
        disable()
        return None
    d = Path(path).expanduser() if path is not None else default_dir()
    d.mkdir(parents=True, exist_ok=True)
    _STATE["dir"] = d
    if _STATE.get("entries_at_start") is None:
        _STATE["entries_at_start"] = _entries(d)
    if "jax" not in sys.modules:  # applied by on_jax_import()
        _STATE["pending"] = ("enable", d)
        return d
    _listen()
    # lazy: JAX is heavy; --help and the CLI's start-up must not import it
    import jax

    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_enable_compilation_cache", True)
    _STATE["pending"] = None
    _one_line_warnings()
    return d


#: The beginnings of JAX's warnings about a cache entry it could not read or write (the
#: program is then compiled as without a cache: results are unaffected).
_CACHE_WARNINGS = ("Error reading persistent compilation cache entry",
                   "Error writing persistent compilation cache entry")


def _one_line_warnings() -> None:
    """Show JAX's warnings about unreadable (corrupted) or unwritable cache entries as one
    line per process on stderr, instead of a multi-line warning per entry."""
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
    counted by `stats()`); deferred like `enable()` while JAX is not imported."""
    _STATE["dir"] = None
    if "jax" not in sys.modules:  # applied by on_jax_import()
        _STATE["pending"] = ("disable", None)
        return None
    _listen()
    # lazy: JAX is heavy; --help and the CLI's start-up must not import it
    import jax

    jax.config.update("jax_enable_compilation_cache", False)
    _STATE["pending"] = None
    return None


def on_jax_import() -> None:
    """Apply what `enable()`/`disable()` asked for before JAX was imported, else what
    `$TUMBLER_ODE_COMPILE_CACHE` asks for (a folder: an explicit opt-in; an unusable
    folder turns the cache off quietly, the command line says so). Called by the package
    when JAX is imported (`tumbler_ode.float64`)."""
    pending = _STATE["pending"]
    if pending is not None:
        _STATE["pending"] = None
        if pending[0] == "enable":
            enable(pending[1])
        else:
            disable()
    elif requested_by_environment():
        try:
            enable()
        except OSError:
            disable()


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


# --------------------------------------------------------------------------------------
# What a command pays before it computes: measured per command line, per cache folder
# --------------------------------------------------------------------------------------

#: File in the cache folder: for each command line run with the cache on, its last cold and
#: warm run (wall seconds of the whole command, seconds compiling or reading programs, the
#: number of programs) and the cache entries its cold run wrote.
HISTORY = "tumbler_ode_startup.json"


def _entries(d: Path) -> set[str]:
    try:
        return {e.name for e in os.scandir(d) if e.name != HISTORY}
    except OSError:
        return set()


def _history(d: Path) -> dict:
    try:
        data = json.loads((d / HISTORY).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def record_run(key: str, wall_s: float) -> None:
    """After a command: store what it paid (`stats()`) under `key` in the cache folder's
    `HISTORY`, as its cold run (some program compiled) or its warm run (every program read
    from the cache). Nothing is stored without a cache folder or when nothing compiled;
    a history that cannot be written is skipped quietly (it only informs estimates)."""
    d = _STATE["dir"]
    s = stats()
    if d is None or s["compiles"] == 0:
        return
    hist = _history(d)
    rec = hist.get(key, {})
    run = {"wall_s": round(float(wall_s), 3), "compile_s": round(s["compile_s"], 3),
           "programs": s["compiles"], "misses": s["misses"], "hits": s["hits"]}
    if s["misses"] > 0 or s["hits"] == 0:
        rec["cold"] = run
        rec["entries"] = sorted(_entries(d) - (_STATE.get("entries_at_start") or set()))
    else:
        rec["warm"] = run
    hist[key] = rec
    try:
        tmp = d / f".{HISTORY}.{os.getpid()}"
        tmp.write_text(json.dumps(hist, indent=1, sort_keys=True) + "\n")
        os.replace(tmp, d / HISTORY)
    except OSError:
        pass


def _fmt_s(s: float) -> str:
    return f"{s:.2g} s" if s < 90 else f"{s / 60:.2g} min"


def startup_line(key: str, guess_s: float) -> str:
    """One line for an estimate: the compilation this command line will pay, from the
    cache's state and the runs of the same command line measured before (`record_run`),
    else `guess_s` (the stated start-up of its method), said to be a guess."""
    d = _STATE["dir"]
    if d is None:
        return (f"compilation: cache off, every program is compiled (stated guess "
                f"~{_fmt_s(guess_s)}; a first run costs several seconds per program)")
    rec = _history(d).get(key)
    if not rec or "cold" not in rec:
        return (f"compilation: not measured for this command line yet (measured and stored "
                f"in {d} after this run); stated guess ~{_fmt_s(guess_s)}")
    cold = rec["cold"]
    if not set(rec.get("entries", ())) <= _entries(d):
        return (f"compilation: cache cold (programs missing from {d}): the last cold run "
                f"compiled {cold['programs']} programs in {_fmt_s(cold['compile_s'])}, "
                f"{_fmt_s(cold['wall_s'])} in all")
    warm = rec.get("warm")
    tail = (f"the last warm run took {_fmt_s(warm['wall_s'])} in all "
            f"({_fmt_s(warm['compile_s'])} reading programs)" if warm else
            f"the cold run took {_fmt_s(cold['wall_s'])} in all, "
            f"{_fmt_s(cold['compile_s'])} of it compiling")
    return f"compilation: cache warm ({cold['programs']} programs of this command cached); {tail}"
