"""The resumable zarr store of a parametric study (one writer: the study's client).

Layout (zarr v3, written through xarray so that `xarray.open_zarr` reads it as a Dataset):

- dims `(eps, theta_z_deg, theta_x_deg, shell, period)`; coordinates `eps`, `theta_z_deg`,
  `theta_x_deg` (degrees), `shell` (index), `period` (`0..p`) and the 2-D coordinate
  `rbar(eps, shell)` (the paper's shell grid depends on `eps`, so `Rbar` is indexed by
  `shell`);
- `I(eps, theta_z_deg, theta_x_deg, shell, period)`: intensity of segregation after each
  period;
- `left_out(...)`: tracers in the flowing layer at each sample (in no bin);
- per run: `tau`, `bias`, `r2`, `rmse` (float64) and `fit_status` (int8 code into
  `mixing.FIT_STATUSES`, `-1` before the run is done), with the CF attributes
  `flag_values`/`flag_meanings` (`-1` is `"missing"`); `open_dataset` adds the decoded
  names as the string variable `fit_status_name`;
- per task (one `(eps, theta_z_deg, theta_x_deg)`, all shells): `done` (bool) and
  `checksum` (int64: 64 bits of BLAKE2b over the task's stored arrays, `task_checksum`;
  0: none, stores written before checksums existed).

Verification (`verify_store`, `tumbler-ode study --verify STORE`): every task is read back
chunk by chunk where a whole-array read fails, and each finished task's arrays are hashed
again and compared with its `checksum`. A task is `missing` (not done), `corrupt` (a chunk
that cannot be read, or a checksum that does not match) or `inconsistent` (marked done with
runs missing, or done without a checksum in a store that has them). `reset_tasks` rewrites
the chunks of such tasks with their fill values, so the resume recomputes exactly them;
`open_dataset` refuses a store with corrupt or inconsistent tasks (naming them) instead of
reading them as done.

Names: one per quantity across the store, the CSV (`study_plots.study_table`), the study
parameters (`StudyParams.theta_z_deg`) and the API at the user's edge (`select(...,
theta_z_deg=...)`, the CLI's `--theta-z-deg`): angles in degrees are `theta_z_deg` and
`theta_x_deg`; `theta_z`, `theta_x` are radians (`mixing.IntensityCurve`, the model
functions). Stores of format 1 (dims `theta_z`, `theta_x` in degrees) are still read:
`open_dataset` renames their dims, and they can be resumed and extended.

A list study (`study.study_params(protocols_deg=...)`) has the same layout: its axes are
the values that occur in the list, its parameters hold `protocols` (triples `(eps,
theta_z_deg, theta_x_deg)`), and only the listed cells are tasks (`wanted_mask`): the
others stay at their fill values, are never written (zarr skips chunks equal to the fill
value) and are neither verified nor counted. It grows like a grid (`extend=True`), to a
longer list or a grid that contains every stored protocol.

zarr and xarray (the `study` extra) are imported where a store is read or written.

Once the last task is written the store's metadata is consolidated (`consolidate`), so
`xarray.open_zarr(path)` opens a finished store without a warning. `select` picks runs by
value (`eps`, `theta_z_deg`, `theta_x_deg`, `rbar`) and makes `rbar` an index of the shells
of one `eps`.

Every array is chunked so that one task owns whole chunks, and zarr's local store writes
each chunk file atomically (temporary file, then rename). A task is written data first and
its `done` flag last, so an interruption at any moment (Ctrl-C, `kill -9`) leaves every
task either complete and marked done or not marked done (and recomputed on resume).
The store is created in a temporary sibling directory and renamed into place, so a store
at `path` is never half-created. Its attributes hold the study parameters (JSON) and their
hash; opening it with other parameters raises `ValueError` naming the differences, unless
`extend=True` and the new grid contains the stored one (`extend_store`).

Extending (`extend_store`, `create_or_open_store(..., extend=True)`,
`study.run_study(..., extend=True)`): a store can grow by new `eps`, angles or shells (the
same `periods`, `N`, `M`, method and solver options). The store is rewritten on the union
grid in a temporary sibling, every finished run copied to its new place, and swapped in by
renames; nothing is recomputed. A run is finished when its `fit_status` is not `-1`; a task
(`done`) is finished when all its shells are, so a task that gained shells is resumed for the
new shells only (`pending_shells`, `write_task(..., shells=...)`).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import warnings
from pathlib import Path
from typing import Any, cast

import numpy as np

from tumbler_ode.analysis.mixing import FIT_STATUSES

__all__ = [
    "STORE_FORMAT",
    "params_hash",
    "create_or_open_store",
    "extend_store",
    "pending_shells",
    "read_store_params",
    "done_mask",
    "wanted_mask",
    "differences",
    "renamed",
    "write_task",
    "task_checksum",
    "verify_store",
    "reset_tasks",
    "StoreCheck",
    "consolidate",
    "is_consolidated",
    "open_dataset",
    "status_names",
    "select",
]

#: Version of the store layout (part of the compatibility check): 2 names the angle dims
#: `theta_z_deg`, `theta_x_deg`; format 1 (`theta_z`, `theta_x`) is still read.
STORE_FORMAT = 2
#: Layouts this version reads, resumes and extends.
READ_FORMATS = (1, 2)
#: Degree-valued angle dims of format 1 and their names now.
_OLD_DIMS = {"theta_z": "theta_z_deg", "theta_x": "theta_x_deg"}
_KIND = "tumbler_ode parametric study"


def params_hash(params: dict) -> str:
    """SHA-256 (hex, 16 digits) of the canonical JSON of a parameter dictionary."""
    text = json.dumps(params, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _dataset(params: dict, attrs: dict):
    # optional: xarray is the study extra
    import xarray as xr

    ne, nz, nx = len(params["eps"]), len(params["theta_z_deg"]), len(params["theta_x_deg"])
    ns, npd = len(params["rbar"][0]), params["periods"] + 1
    d3 = ("eps", "theta_z_deg", "theta_x_deg")
    d4 = d3 + ("shell",)
    d5 = d4 + ("period",)
    s3, s4, s5 = (ne, nz, nx), (ne, nz, nx, ns), (ne, nz, nx, ns, npd)
    flags = " ".join(status_names())
    data = {
        "I": (d5, np.full(s5, np.nan), {"long_name": "intensity of segregation I(n)"}),
        "left_out": (d5, np.full(s5, -1, np.int32),
                     {"long_name": "tracers in the flowing layer at sample n (in no bin)"}),
        "tau": (d4, np.full(s4, np.nan), {"long_name": "fitted decay time", "units": "periods"}),
        "bias": (d4, np.full(s4, np.nan), {"long_name": "fitted asymptotic intensity"}),
        "r2": (d4, np.full(s4, np.nan), {"long_name": "coefficient of determination of the fit"}),
        "rmse": (d4, np.full(s4, np.nan), {"long_name": "root-mean-squared error of the fit"}),
        "fit_status": (d4, np.full(s4, -1, np.int8),
                       {"long_name": "fit status (mixing.fit_tau_bias)",
                        "flag_values": list(range(-1, len(FIT_STATUSES))),
                        "flag_meanings": flags}),
        "done": (d3, np.zeros(s3, bool), {"long_name": "run finished and persisted"}),
        "checksum": (d3, np.zeros(s3, np.int64),
                     {"long_name": "BLAKE2b-64 of the task's stored arrays (0: none)"}),
    }
    coords = {
        "eps": ("eps", np.asarray(params["eps"], np.float64), {"long_name": "layer depth"}),
        "theta_z_deg": ("theta_z_deg", np.asarray(params["theta_z_deg"], np.float64),
                        {"units": "degree", "long_name": "rotation angle about z"}),
        "theta_x_deg": ("theta_x_deg", np.asarray(params["theta_x_deg"], np.float64),
                        {"units": "degree", "long_name": "rotation angle about x"}),
        "shell": ("shell", np.arange(ns)),
        "period": ("period", np.arange(npd)),
        "rbar": (("eps", "shell"), np.asarray(params["rbar"], np.float64),
                 {"long_name": "shell label Rbar"}),
    }
    ds = xr.Dataset({k: (v[0], v[1], v[2]) for k, v in data.items()}, coords=coords, attrs=attrs)
    enc = {}
    for k, (dims, arr, _) in data.items():
        chunks = tuple(1 if d in d3 else arr.shape[i] for i, d in enumerate(dims))
        e: dict[str, Any] = {"chunks": chunks}
        if arr.dtype.kind in "biu":
            e["_FillValue"] = None  # keep integer codes as integers when read back
        enc[k] = e
    return ds, enc


def read_store_params(path) -> dict:
    """The parameters recorded in a study store (raises `ValueError` if `path` is not one)."""
    # optional: zarr is the study extra
    import zarr

    path = Path(path)
    if not path.exists():
        raise ValueError(f"no study store at {str(path)!r}")
    try:
        g = zarr.open_group(str(path), mode="r")
        attrs = dict(g.attrs)
    except Exception as e:  # noqa: BLE001 - any failure means: not a readable store
        raise ValueError(f"{str(path)!r} is not a readable zarr store: {e}") from None
    if attrs.get("kind") != _KIND or "study_params" not in attrs:
        raise ValueError(f"{str(path)!r} exists but is not a tumbler_ode study store")
    if attrs.get("store_format") not in READ_FORMATS:
        raise ValueError(f"{str(path)!r} has store format {attrs.get('store_format')!r}, "
                         f"this version reads {', '.join(map(str, READ_FORMATS))}")
    return json.loads(cast(str, attrs["study_params"]))  # written by json.dumps


def _position(axis, value) -> int:
    """Index of `value` on `axis` (to 1e-9), -1 if absent."""
    k = np.flatnonzero(np.abs(np.asarray(axis, np.float64) - float(value)) <= 1e-9)
    return int(k[0]) if len(k) else -1


def wanted_mask(params: dict) -> np.ndarray:
    """Boolean array `(eps, theta_z_deg, theta_x_deg)`: the study's tasks. Every cell of a
    grid study; the listed cells of a list study (`params["protocols"]`, triples `(eps,
    theta_z_deg, theta_x_deg)` on the store's axes)."""
    axes = (params["eps"], params["theta_z_deg"], params["theta_x_deg"])
    shape = tuple(len(a) for a in axes)
    if params.get("protocols") is None:
        return np.ones(shape, bool)
    mask = np.zeros(shape, bool)
    for p in params["protocols"]:
        ix = tuple(_position(a, v) for a, v in zip(axes, p, strict=True))
        if min(ix) < 0:
            raise ValueError(f"protocol {list(p)} is not on the store's axes")
        mask[ix] = True
    return mask


def differences(a: dict, b: dict) -> list[str]:
    """One `"key: store X vs requested Y"` line per key whose values differ."""
    out = []
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            va, vb = json.dumps(a.get(k)), json.dumps(b.get(k))
            va = va if len(va) < 60 else va[:57] + "..."
            vb = vb if len(vb) < 60 else vb[:57] + "..."
            out.append(f"{k}: store {va} vs requested {vb}")
    return out


#: Parameters an extension must keep (the grids eps, angles and shells may grow).
FIXED_KEYS = ("periods", "N", "M", "method", "solver_opts")


def _positions(old, new, what):
    """Index of each `old` value in `new` (to 1e-9), or `ValueError` naming the missing."""
    new = np.asarray(new, np.float64)
    out = []
    for v in old:
        k = np.flatnonzero(np.abs(new - float(v)) <= 1e-9)
        if not len(k):
            raise ValueError(f"cannot extend: {what} {float(v):g} of the store is not in the "
                             "requested grid (an extension keeps every stored run)")
        out.append(int(k[0]))
    return np.asarray(out, int)


def extension_map(old: dict, new: dict):
    """Where the runs of a store with parameters `old` go in a store with `new`:
    `(ie, iz, ix, shells)` with `shells[k]` the new shell indices of the old `eps[k]`.

    **Raises:** `ValueError` if a fixed parameter (`FIXED_KEYS`) differs or a stored value
    is missing from the new grid."""
    diff = [k for k in FIXED_KEYS if old.get(k) != new.get(k)]
    if diff:
        raise ValueError("cannot extend: " + "; ".join(differences(
            {k: old.get(k) for k in diff}, {k: new.get(k) for k in diff}))
            + " (only eps, theta_z_deg, theta_x_deg and rbar may grow)")
    ie = _positions(old["eps"], new["eps"], "eps")
    iz = _positions(old["theta_z_deg"], new["theta_z_deg"], "theta_z_deg")
    ix = _positions(old["theta_x_deg"], new["theta_x_deg"], "theta_x_deg")
    sh = [_positions(old["rbar"][k], new["rbar"][e], f"rbar (eps {old['eps'][k]:g})")
          for k, e in enumerate(ie)]
    kept = wanted_mask(new)[np.ix_(ie, iz, ix)]
    lost = np.argwhere(wanted_mask(old) & ~kept)
    if len(lost):
        a, b, c = lost[0]
        raise ValueError(f"cannot extend: the protocol (eps {old['eps'][a]:g}, theta_z "
                         f"{old['theta_z_deg'][b]:g}, theta_x {old['theta_x_deg'][c]:g}) of the "
                         f"store is not in the requested list ({len(lost)} stored protocol(s) "
                         "missing; an extension keeps every stored run)")
    return ie, iz, ix, sh


def extend_store(path, params: dict, attrs: dict | None = None) -> dict:
    """Grow the study store at `path` to the grid of `params` without recomputing.

    The new grid must contain the stored one (every stored `eps`, angle and, per `eps`,
    shell), with the same `FIXED_KEYS`. A new store is written on the new grid in a
    temporary sibling, the stored runs (finished or not) copied to their places, `done`
    set for tasks whose every shell is finished; then the old store is renamed aside, the
    new one into place, and the old one removed. Attributes: those of the old store, with
    the new parameters, `attrs` and `extended_from` (the old parameters' hash).

    **Returns:** `{"runs_kept": k, "runs_new": n}` (finished runs copied, runs to compute).
    """
    # optional: xarray is the study extra
    import xarray as xr

    path = Path(path)
    old = read_store_params(path)
    ie, iz, ix, sh = extension_map(old, params)
    src = xr.open_zarr(str(path), consolidated=is_consolidated(path)).load()
    keep = {k: v for k, v in src.attrs.items()
            if k not in ("study_params", "params_hash", "extended_from")}
    full = dict(keep)
    full.update(attrs or {})
    full.update({"kind": _KIND, "store_format": STORE_FORMAT,
                 "study_params": json.dumps(params, sort_keys=True),
                 "params_hash": params_hash(params),
                 "extended_from": src.attrs.get("params_hash", "")})
    ds, enc = _dataset(params, full)
    src = renamed(src)
    for name in ("I", "left_out", "tau", "bias", "r2", "rmse", "fit_status"):
        new = ds[name].values
        old_v = src[name].transpose("eps", "theta_z_deg", "theta_x_deg", "shell", ...).values
        for k, e in enumerate(ie):
            new[np.ix_([e], iz, ix, sh[k])] = old_v[k][None][:, :, :, : len(sh[k])]
        ds[name].values = new
    finished = ds["fit_status"].values >= 0
    ds["done"].values = finished.all(axis=-1)
    for ix in zip(*np.nonzero(ds["done"].values), strict=True):  # of the new task arrays
        ds["checksum"].values[ix] = task_checksum({n: ds[n].values[ix] for n in TASK_ARRAYS})
    runs_kept = int(finished.sum())
    tmp = path.parent / f".{path.name}.extending-{os.getpid()}"
    aside = path.parent / f".{path.name}.replaced-{os.getpid()}"
    for t in (tmp, aside):
        if t.exists():
            shutil.rmtree(t)
    ds.to_zarr(str(tmp), mode="w-", encoding=enc, zarr_format=3, consolidated=False)
    os.rename(path, aside)
    os.rename(tmp, path)
    shutil.rmtree(aside, ignore_errors=True)
    # optional: zarr is the study extra
    import zarr

    if done_mask(zarr.open_group(str(path), mode="r")).all():
        consolidate(str(path))
    return {"runs_kept": runs_kept, "runs_new": int(finished.size - runs_kept)}


def create_or_open_store(path, params: dict, attrs: dict | None = None, *,
                         extend: bool = False):
    """Open the study store at `path` for writing, creating it if it does not exist.

    **Arguments:**

    - `path`: directory of the zarr store.
    - `params`: the study parameters (a JSON-serialisable dict, `StudyParams.to_dict()`).
    - `attrs`: extra attributes recorded at creation (version, conventions).

    **Returns:** `(group, created)`: the writable `zarr.Group` and whether it was created.

    - `extend`: a store with a smaller grid (fewer eps, angles or shells, the same other
      parameters) is grown to `params` first (`extend_store`; no run is recomputed).

    **Raises:** `ValueError` if `path` holds something else than a study store, or a store
    of a study with other parameters (the message lists the differences).
    """
    # optional: zarr is the study extra
    import zarr

    path = Path(path)
    if path.exists():
        old = read_store_params(path)
        diff = differences(old, params)
        if diff and extend:
            extend_store(path, params, attrs)
            return zarr.open_group(str(path), mode="r+"), False
        if diff:
            raise ValueError(f"the store {str(path)!r} holds a study with other parameters ("
                             + "; ".join(diff) + "): choose another store or the same "
                             "parameters to resume")
        return zarr.open_group(str(path), mode="r+"), False
    if not path.parent.exists():
        raise ValueError(f"the directory of the store {str(path.parent)!r} does not exist")
    full = {"kind": _KIND, "store_format": STORE_FORMAT,
            "study_params": json.dumps(params, sort_keys=True),
            "params_hash": params_hash(params)}
    full.update(attrs or {})
    ds, enc = _dataset(params, full)
    tmp = path.parent / f".{path.name}.creating-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    _remove_stale_creating(path)
    ds.to_zarr(str(tmp), mode="w-", encoding=enc, zarr_format=3, consolidated=False)
    try:
        os.rename(tmp, path)  # atomic: the store appears complete or not at all
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        if path.exists():  # created concurrently by someone else: check it instead
            return create_or_open_store(path, params, attrs)
        raise
    return zarr.open_group(str(path), mode="r+"), True


def _remove_stale_creating(path: Path) -> None:
    """Remove `.NAME.creating-PID` folders left by a creation that was killed (its process
    is gone), saying so on stderr; a live creator's folder is left alone."""
    for stale in path.parent.glob(f".{path.name}.creating-*"):
        try:
            pid = int(stale.name.rsplit("-", 1)[1])
        except ValueError:
            continue
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
            continue  # alive
        except ProcessLookupError:
            pass
        except PermissionError:
            continue  # alive, another user's
        shutil.rmtree(stale, ignore_errors=True)
        print(f"tumbler-ode: removed {stale} (left by a killed store creation, pid {pid})",
              file=sys.stderr)


def done_mask(group) -> np.ndarray:
    """Boolean array `(eps, theta_z, theta_x)`: which tasks are finished and persisted."""
    return np.asarray(group["done"][...], dtype=bool)


def pending_shells(group, index: tuple[int, int, int]) -> np.ndarray:
    """Shell indices of task `index` whose run is not finished (`fit_status == -1`)."""
    i, j, k = index
    return np.flatnonzero(np.asarray(group["fit_status"][i, j, k]) < 0)


def write_task(group, index: tuple[int, int, int], I, left_out, fit, shells=None) -> None:
    """Persist one task (all shells of one `(eps, theta_z, theta_x)`, or the shells
    `shells` of it): data, then `done` (once every shell of the task is finished).

    **Arguments:**

    - `group`: the writable store (`create_or_open_store`).
    - `index`: `(i_eps, i_theta_z, i_theta_x)`.
    - `I`, `left_out`: arrays of shape `(shells, periods + 1)`.
    - `fit`: a `mixing.TauBiasFit` of arrays of shape `(shells,)`.
    - `shells`: the shell indices the rows belong to (default: all, in order).
    """
    code = {s: i for i, s in enumerate(FIT_STATUSES)}
    i, j, k = index
    sel = slice(None) if shells is None else np.asarray(shells, int)

    def put(name, v):
        if shells is None:
            group[name][i, j, k] = v
        else:  # read-modify-write of the task's own chunk
            cur = np.asarray(group[name][i, j, k])
            cur[sel] = v
            group[name][i, j, k] = cur

    put("I", np.asarray(I, np.float64))
    put("left_out", np.asarray(left_out, np.int32))
    for name in ("tau", "bias", "r2", "rmse"):
        put(name, np.asarray(getattr(fit, name), np.float64))
    put("fit_status", np.array([code[str(s)] for s in fit.status], np.int8))
    if shells is not None and (np.asarray(group["fit_status"][i, j, k]) < 0).any():
        return  # other shells of the task still to run
    if "checksum" in group:  # of the arrays as stored (read back), before `done`
        group["checksum"][i, j, k] = task_checksum(
            {n: np.asarray(group[n][i, j, k]) for n in TASK_ARRAYS})
    group["done"][i, j, k] = True  # last: the task counts as done only once all is written


#: The arrays of a task that its checksum covers (in this order).
TASK_ARRAYS = ("I", "left_out", "tau", "bias", "r2", "rmse", "fit_status")
_DTYPES = {"I": "<f8", "left_out": "<i4", "tau": "<f8", "bias": "<f8", "r2": "<f8",
           "rmse": "<f8", "fit_status": "i1"}


def task_checksum(arrays: dict) -> int:
    """64 bits of BLAKE2b over one task's arrays (`TASK_ARRAYS`, each in its stored dtype,
    little-endian, C order) as a nonzero int64 (0 means "no checksum")."""
    h = hashlib.blake2b(digest_size=8)
    for n in TASK_ARRAYS:
        a = np.ascontiguousarray(np.asarray(arrays[n]).astype(_DTYPES[n], copy=False))
        h.update(n.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    v = int.from_bytes(h.digest(), "little", signed=True)
    return v if v else 1


class StoreCheck:
    """What `verify_store` found: `ok`, `missing`, `corrupt`, `inconsistent` (lists of task
    indices `(i_eps, i_theta_z, i_theta_x)`), `why` (task -> reason), `labels` (task ->
    `(eps 0.15, theta_z 5, theta_x 30)`), `n_tasks`, `checksums` (whether the store has
    them)."""

    def __init__(self, n_tasks: int, checksums: bool):
        self.n_tasks = n_tasks
        self.checksums = checksums
        self.ok: list[tuple[int, int, int]] = []
        self.missing: list[tuple[int, int, int]] = []
        self.corrupt: list[tuple[int, int, int]] = []
        self.inconsistent: list[tuple[int, int, int]] = []
        self.why: dict[tuple[int, int, int], str] = {}
        self.labels: dict[tuple[int, int, int], str] = {}

    @property
    def bad(self) -> list[tuple[int, int, int]]:
        """Tasks to recompute although (or because) they look done: corrupt, inconsistent."""
        return self.corrupt + self.inconsistent

    def summary(self) -> str:
        return (f"{self.n_tasks} tasks: {len(self.ok)} ok, {len(self.missing)} missing, "
                f"{len(self.corrupt)} corrupt, {len(self.inconsistent)} inconsistent"
                + ("" if self.checksums else " (a store without checksums: chunks checked "
                                              "for readability only)"))

    def lines(self) -> list[str]:
        """One line per corrupt or inconsistent task (missing ones are only counted)."""
        out = []
        for kind, ixs in (("corrupt", self.corrupt), ("inconsistent", self.inconsistent)):
            for ix in ixs:
                out.append(f"{kind}: task {self.labels.get(ix, ix)}: {self.why.get(ix, '')}")
        return out


def _chunk_name(name: str, ix, ndim: int) -> str:
    return f"{name}/c/" + "/".join(str(v) for v in (tuple(ix) + (0,) * (ndim - 3)))


def verify_store(group_or_path) -> StoreCheck:
    """Check every task of a study store (read-only): see the module's "Verification".

    **Returns:** a `StoreCheck`. **Raises:** `ValueError` if it is not a study store."""
    # optional: zarr is the study extra
    import zarr

    if isinstance(group_or_path, str | os.PathLike):
        read_store_params(group_or_path)
        group = zarr.open_group(str(group_or_path), mode="r")
    else:
        group = group_or_path
    params = json.loads(str(group.attrs["study_params"]))
    shape = (len(params["eps"]), len(params["theta_z_deg"]), len(params["theta_x_deg"]))
    names = ("done",) + TASK_ARRAYS + (("checksum",) if "checksum" in group else ())
    data: dict[str, Any] = {}
    bad_chunk: dict[tuple[int, int, int], str] = {}
    tasks: list[tuple[int, int, int]] = [(int(a), int(b), int(c))
                                         for a, b, c in np.argwhere(wanted_mask(params))]
    for n in names:
        arr = cast(Any, group[n])  # an Array
        try:
            data[n] = np.asarray(arr[...])  # type: ignore[index]  # an Array
            continue
        except Exception:  # noqa: BLE001 - a chunk that cannot be decoded: find it
            pass
        full = None
        for ix in tasks:
            try:
                v = np.asarray(arr[ix])  # type: ignore[index]
            except Exception as e:  # noqa: BLE001
                msg = " ".join(str(e).split())[:120] or type(e).__name__
                bad_chunk.setdefault(ix, f"chunk {_chunk_name(n, ix, arr.ndim)} cannot be "
                                         f"read ({type(e).__name__}: {msg})")
                continue
            if full is None:
                full = np.zeros(shape + v.shape, v.dtype)
            full[ix] = v
        data[n] = full
    rep = StoreCheck(len(tasks), "checksum" in group)
    for ix in tasks:
        ie, iz, ixx = ix
        rep.labels[ix] = (f"(eps {params['eps'][ie]:g}, theta_z {params['theta_z_deg'][iz]:g}, "
                          f"theta_x {params['theta_x_deg'][ixx]:g})")
        if ix in bad_chunk:
            rep.corrupt.append(ix)
            rep.why[ix] = bad_chunk[ix]
            continue
        if not bool(data["done"][ix]):
            rep.missing.append(ix)
            continue
        fs = data["fit_status"][ix]
        if (np.asarray(fs) < 0).any():
            rep.inconsistent.append(ix)
            rep.why[ix] = "marked done with runs missing (fit_status -1)"
            continue
        if "checksum" in data:
            stored = int(data["checksum"][ix])
            if stored == 0:
                rep.inconsistent.append(ix)
                rep.why[ix] = "marked done without a checksum"
                continue
            now = task_checksum({n: data[n][ix] for n in TASK_ARRAYS})
            if now != stored:
                rep.corrupt.append(ix)
                rep.why[ix] = (f"the stored arrays do not match the task's checksum "
                               f"({now & (2**64 - 1):016x} != {stored & (2**64 - 1):016x})")
                continue
        rep.ok.append(ix)
    return rep


def reset_tasks(group, tasks) -> None:
    """Rewrite every chunk of `tasks` with its fill value (`NaN`, `-1`, not done, no
    checksum), replacing unreadable chunk files, so that they are recomputed in full."""
    fill = {"I": np.nan, "left_out": -1, "tau": np.nan, "bias": np.nan, "r2": np.nan,
            "rmse": np.nan, "fit_status": -1}
    for ix in tasks:
        i, j, k = ix
        group["done"][i, j, k] = False  # first: the task no longer counts as done
        if "checksum" in group:
            group["checksum"][i, j, k] = 0
        for n, v in fill.items():
            arr = group[n]
            arr[i, j, k] = np.full(arr.shape[3:], v, dtype=arr.dtype)


def consolidate(group_or_path) -> None:
    """Consolidate the store's metadata (one `zarr.json` that lists every array), so that
    `xarray.open_zarr` opens it without probing each array and without a warning.

    Called by `run_study` once every task is done (not by `write_task`: that would read the
    whole `done` array, one chunk a task, after every task, on the client); safe to call
    again (idempotent) and at
    any time: chunks are data, not metadata, so the consolidated metadata stays valid when
    tasks are written later. zarr's local store writes `zarr.json` atomically.
    """
    # optional: zarr is the study extra
    import zarr

    target = group_or_path.store if hasattr(group_or_path, "store") else str(group_or_path)
    with warnings.catch_warnings():
        # zarr 3 marks consolidated metadata as not yet part of the v3 specification
        warnings.filterwarnings("ignore", message=".*[Cc]onsolidated metadata.*")
        zarr.consolidate_metadata(target)


def is_consolidated(path) -> bool:
    """Whether the store at `path` has consolidated metadata."""
    meta = Path(path) / "zarr.json"
    try:
        return json.loads(meta.read_text()).get("consolidated_metadata") is not None
    except (OSError, ValueError):
        return False


def status_names() -> tuple[str, ...]:
    """Names of the `fit_status` codes `-1, 0, 1, ...`: `"missing"` (run not done), then
    `mixing.FIT_STATUSES`. Index with `code + 1`."""
    return ("missing",) + tuple(FIT_STATUSES)


def open_dataset(path, verify: bool = True):
    """Open a study store as an `xarray.Dataset` (lazy).

    `verify`: check every task first (`verify_store`) and refuse a store with corrupt or
    inconsistent tasks (a `ValueError` naming them; `tumbler-ode study STORE` recomputes
    them), so that no damaged run is read as done.

    `fit_status` stays the int8 code (CF flags in its attributes); the decoded names are
    added as the string variable `fit_status_name` (`"missing"` for runs not done), the
    names of `mixing.TauBiasFit.status` and of the `fit_status` column of
    `study_plots.study_table`.

    **Raises:** `ValueError` if `path` is not a study store.
    """
    # optional: xarray is the study extra
    import xarray as xr

    read_store_params(path)
    if verify:
        rep = verify_store(path)
        if rep.bad:
            first = "; ".join(rep.lines()[:3])
            more = f" (and {len(rep.bad) - 3} more)" if len(rep.bad) > 3 else ""
            raise ValueError(f"the study store {str(path)!r} has {len(rep.corrupt)} corrupt "
                             f"and {len(rep.inconsistent)} inconsistent task(s): {first}"
                             f"{more}; rerun the study on it to recompute them")
    ds = renamed(xr.open_zarr(str(path), consolidated=is_consolidated(path)))
    names = np.asarray(status_names())
    codes = ds["fit_status"].values.astype(np.int64)  # small: one int8 per run
    ds["fit_status_name"] = ds["fit_status"].copy(data=names[np.clip(codes + 1, 0, None)])
    ds["fit_status_name"].attrs = {"long_name": "fit status name (decoded fit_status)"}
    return ds


def renamed(ds):
    """A format-1 Dataset with its angle dims renamed to `theta_z_deg`, `theta_x_deg`."""
    old = {a: b for a, b in _OLD_DIMS.items() if a in ds.dims and b not in ds.dims}
    return ds.rename(old) if old else ds


def _sel_values(ds, name, value, tol, nearest):
    """`ds.sel` by coordinate value within `tol` (or the nearest one), with a clear error."""
    if value is None:
        return ds
    vals = np.atleast_1d(np.asarray(value, dtype=np.float64))
    coord = ds[name].values
    idx = []
    for v in vals:
        k = int(np.argmin(np.abs(coord - v)))
        if not nearest and abs(coord[k] - v) > tol:
            raise ValueError(f"{name} = {v:g} is not in the store (values: "
                             f"{', '.join(f'{c:g}' for c in coord)}); pass nearest=True for "
                             f"the closest one")
        idx.append(k)
    return ds.isel({name: idx[0] if np.ndim(value) == 0 else idx})


def select(ds_or_store, eps=None, theta_z_deg=None, theta_x_deg=None, rbar=None, *,
           tol: float = 1e-9, nearest: bool = False, **old_names):
    """Runs of a study by parameter value.

    **Arguments:**

    - `ds_or_store`: a Dataset from `open_dataset` / `study.load_study`, or a store path.
    - `eps`, `theta_z_deg`, `theta_x_deg`, `rbar`: a value or a list of values each
      (`None`: all); angles in degrees, as in the store. A scalar drops the dimension, a
      list keeps it. (`theta_z=`, `theta_x=` of earlier versions are accepted with a
      `DeprecationWarning`.)
    - `tol`: values must match a stored value to within `tol`; `nearest=True` takes the
      closest stored value instead.

    With a single `eps` (given as a scalar, or the only one in the store) the shells are
    indexed by `rbar`: the `shell` dimension becomes `rbar` (with `shell` kept as a
    coordinate), so the result also supports `.sel(rbar=...)`.

    **Returns:** the selected `xarray.Dataset`.

    **Raises:** `ValueError` for a value that is not in the store, or `rbar` with several
    `eps` (the shells differ per `eps`: choose one).
    """
    if old_names:
        bad = set(old_names) - set(_OLD_DIMS)
        if bad:
            raise TypeError(f"select() got unexpected keyword argument(s) {sorted(bad)}")
        warnings.warn("select(theta_z=, theta_x=) are now theta_z_deg=, theta_x_deg= "
                      "(degrees)", DeprecationWarning, stacklevel=2)
        theta_z_deg = old_names.get("theta_z", theta_z_deg)
        theta_x_deg = old_names.get("theta_x", theta_x_deg)
    ds = open_dataset(ds_or_store) if isinstance(ds_or_store, str | Path) else ds_or_store
    ds = renamed(ds)
    ds = _sel_values(ds, "eps", eps, tol, nearest)
    if "eps" in ds.dims and ds.sizes["eps"] == 1:
        ds = ds.isel(eps=0)
    ds = _sel_values(ds, "theta_z_deg", theta_z_deg, tol, nearest)
    ds = _sel_values(ds, "theta_x_deg", theta_x_deg, tol, nearest)
    if "eps" in ds.dims:
        if rbar is not None:
            raise ValueError("rbar selects shells of one eps (the shells differ per eps): "
                             "give a single eps as well")
        return ds
    if "shell" in ds.dims:
        ds = ds.swap_dims(shell="rbar")
    return _sel_values(ds, "rbar", rbar, tol, nearest) if "rbar" in ds.dims else ds
