"""Running a scene: the atomic output folder, the manifest, stale partial folders
(`run_scene`, `RunResult`, `remove_stale_partials`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from tumbler_ode import __version__, guard
from tumbler_ode import progress as progress_lines
from tumbler_ode.scenes.engine import Engine
from tumbler_ode.scenes.outputs import Step
from tumbler_ode.scenes.plan import estimate_plan, plan_scene
from tumbler_ode.scenes.scene import Scene
from tumbler_ode.scenes.schema import SceneError


@dataclasses.dataclass(frozen=True)
class RunResult:
    """Where a run wrote its outputs, and its manifest (as written)."""

    directory: Path
    files: tuple[str, ...]
    manifest: dict


def _run_step(st: Step, scene: Scene, eng: Engine, tmp: Path) -> dict:
    """Run one planned step (`st.output.run`) and check that it wrote exactly the files of
    its plan (`RuntimeError` otherwise). **Returns:** its summary."""
    if st.output is None:
        raise RuntimeError(f"step {st.name} has no output to run it (a plan_scene step has)")
    before = set(os.listdir(tmp))
    summary = st.output.run(st, scene, eng, tmp)
    written = set(os.listdir(tmp)) - before
    if written != set(st.files):
        raise RuntimeError(f"step {st.name} wrote {sorted(written)}, its plan lists "
                           f"{sorted(st.files)}")
    return summary


def _check_destination(final: Path) -> None:
    if final.exists() and not final.is_dir():
        raise SceneError(f"--out: {final} exists and is not a folder")
    if final.is_dir() and any(final.iterdir()) and not (final / "manifest.json").exists():
        raise SceneError(f"--out: {final} exists and is not the output folder of a scene (no "
                         "manifest.json); remove it or choose another --out")


def _versions() -> dict:
    v = {"tumbler_ode": __version__, "jax": jax.__version__, "numpy": np.__version__}
    for mod in ("diffrax", "scipy"):
        if mod in sys.modules:
            v[mod] = sys.modules[mod].__version__
    return v


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover - someone else's live process
        return True
    return True


def remove_stale_partials(parent: Path, name: str, log=None) -> list[Path]:
    """Remove `.NAME.partial-PID-*` and `.NAME.old-PID-*` folders left in `parent` by runs
    whose process is gone (killed with SIGKILL, or a crash); folders of live processes stay.

    **Returns:** the folders removed (each reported through `log`)."""
    removed: list[Path] = []
    if not parent.is_dir():
        return removed
    for kind in ("partial", "old"):
        for d in parent.glob(f".{name}.{kind}-*"):
            try:
                pid = int(d.name[len(f".{name}.{kind}-"):].split("-", 1)[0])
            except ValueError:
                continue
            if pid == os.getpid() or _pid_alive(pid):
                continue
            if d.is_symlink():  # an output name that was a symlink, renamed aside
                d.unlink()
            else:
                shutil.rmtree(d, ignore_errors=True)
            if not os.path.lexists(d):
                removed.append(d)
                if log:
                    log(f"removed {d} (left by an interrupted run, process {pid} is gone)")
    return removed


def run_scene(scene: Scene, out="out", *, log: Callable[[str], None] | None = None,
              progress: bool = False, allow_large: bool | None = None) -> RunResult:
    """Run a scene's plan; write its outputs and `manifest.json` into `out/<scene name>/`.

    Everything is written into a temporary sibling folder first; the manifest comes last
    (with `"complete": true`), then the folder replaces `out/<name>` (which must be absent,
    empty, or the output of an earlier scene run). On any failure or interrupt (SIGINT or
    SIGTERM under `guard.interrupts`) the temporary folder is removed and `out/<name>` is
    left as it was; temporary folders of killed runs (SIGKILL) are removed by the next run
    (`remove_stale_partials`). `progress`: a tqdm bar over the steps (stderr).
    `allow_large`: run a plan estimated above `guard.WORK_BUDGET_S` instead of refusing it.

    **Returns:** a `RunResult`. **Raises:** `SceneError` for an unusable `out`;
    `guard.CostError` when the plan's buffers cannot fit in memory or it is above the
    budget; `guard.Interrupted`
    when interrupted; the error of a failing step otherwise.
    """
    steps = plan_scene(scene)
    guard.check_output(out, "dir", "--out")
    final = Path(out) / scene.name
    _check_destination(final)
    estimate_plan(scene, steps).refuse_if_too_big(scene.source, allow_large=allow_large,
                                                  override="allow_large=True")
    final.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_partials(final.parent, scene.name, log)
    tmp = final.parent / f".{scene.name}.partial-{os.getpid()}-{time.time_ns()}"
    tmp.mkdir()
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    t_all = time.perf_counter()
    bar = None
    current = [0, ""]
    try:
        eng = Engine(scene)
        records, files = [], []
        if progress and len(steps) > 0:
            bar = progress_lines.bar(len(steps), unit="step", desc=scene.name)
        for i, st in enumerate(steps, 1):
            current[:] = [i, st.name]
            if log:
                log(f"{scene.name}: {st.name} ...")
            t0 = time.perf_counter()
            with guard.allow_large(bool(allow_large)):  # the plan was accepted as a whole
                summary = _run_step(st, scene, eng, tmp)
            dt = time.perf_counter() - t0
            fs = list(st.files)
            records.append({"name": st.name, "seconds": round(dt, 4), "files": fs,
                            "maps": st.maps, "summary": _jsonable(summary)})
            files += fs
            if log:
                log(f"{scene.name}: {st.name} done in {dt:.2f} s: {', '.join(fs)}")
            if bar is not None:
                bar.update(1)
        manifest: dict[str, Any] = {
            "complete": True,
            "scene_name": scene.name,
            "source": scene.source,
            "scene": scene.as_dict(),
            "versions": _versions(),
            "plan": [st.as_dict() for st in steps],
            "steps": records,
            "integrator_used": any(st.integrator for st in steps),
            "files": files + ["manifest.json"],
            "timings": {"total_s": round(time.perf_counter() - t_all, 4),
                        **{r["name"]: r["seconds"] for r in records}},
            "started": started,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
        old = None
        if os.path.lexists(final):
            old = final.parent / f".{scene.name}.old-{os.getpid()}-{time.time_ns()}"
            final.rename(old)
        tmp.rename(final)
        if old is not None:
            if old.is_symlink():  # the output name was a symlink: remove the link only
                old.unlink()
            else:
                shutil.rmtree(old, ignore_errors=True)
    except KeyboardInterrupt as e:
        shutil.rmtree(tmp, ignore_errors=True)
        step = f"during step {current[0]} of {len(steps)} ({current[1]})" if current[0] else \
            "before the first step"
        raise guard.Interrupted.wrap(
            e, f"{step}; no output written ({final} left as it was); rerun the same "
               "command") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if bar is not None:
            bar.close()
    return RunResult(final, tuple(manifest["files"]), manifest)


def _jsonable(v):
    return json.loads(json.dumps(v, default=lambda o: o.tolist() if hasattr(o, "tolist")
                                 else str(o)))
