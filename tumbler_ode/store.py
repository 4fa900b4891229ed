"""The resumable zarr store of a parametric study (one writer: the study's client).

Layout (zarr v3, written through xarray so that `xarray.open_zarr` reads it as a Dataset):

- dims `(eps, theta_z, theta_x, shell, period)`; coordinates `eps`, `theta_z`, `theta_x`
  (degrees), `shell` (index), `period` (`0..p`) and the 2-D coordinate `rbar(eps, shell)`
  (the paper's shell grid depends on `eps`, so `Rbar` is indexed by `shell`);
- `I(eps, theta_z, theta_x, shell, period)`: intensity of segregation after each period;
- `left_out(...)`: tracers in the flowing layer at each sample (in no bin);
- per run: `tau`, `bias`, `r2`, `rmse` (float64) and `fit_status` (int8 code into
  `mixing.FIT_STATUSES`, `-1` before the run is done), with the CF attributes
  `flag_values`/`flag_meanings` (`-1` is `"missing"`); `open_dataset` adds the decoded
  names as the string variable `fit_status_name`;
- per task (one `(eps, theta_z, theta_x)`, all shells): `done` (bool).

Once the last task is written the store's metadata is consolidated (`consolidate`), so
`xarray.open_zarr(path)` opens a finished store without a warning. `select` picks runs by
value (`eps`, angles in degrees, `rbar`) and makes `rbar` an index of the shells of one
`eps`.

Every array is chunked so that one task owns whole chunks, and zarr's local store writes
each chunk file atomically (temporary file, then rename). A task is written data first and
its `done` flag last, so an interruption at any moment (Ctrl-C, `kill -9`) leaves every
task either complete and marked done or not marked done (and recomputed on resume).
The store is created in a temporary sibling directory and renamed into place, so a store
at `path` is never half-created. Its attributes hold the study parameters (JSON) and their
hash; opening it with other parameters raises `ValueError` naming the differences.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np

__all__ = [
    "STORE_FORMAT",
    "params_hash",
    "create_or_open_store",
    "read_store_params",
    "done_mask",
    "write_task",
    "consolidate",
    "is_consolidated",
    "open_dataset",
    "status_names",
    "select",
]

#: Version of the store layout (part of the compatibility check).
STORE_FORMAT = 1
_KIND = "tumbler_ode parametric study"


def params_hash(params: dict) -> str:
    """SHA-256 (hex, 16 digits) of the canonical JSON of a parameter dictionary."""
    text = json.dumps(params, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _dataset(params: dict, attrs: dict):
    import xarray as xr

    from .mixing import FIT_STATUSES

    ne, nz, nx = len(params["eps"]), len(params["theta_z_deg"]), len(params["theta_x_deg"])
    ns, npd = len(params["rbar"][0]), params["periods"] + 1
    d3, d4 = ("eps", "theta_z", "theta_x"), ("eps", "theta_z", "theta_x", "shell")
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
    }
    coords = {
        "eps": ("eps", np.asarray(params["eps"], np.float64), {"long_name": "layer depth"}),
        "theta_z": ("theta_z", np.asarray(params["theta_z_deg"], np.float64),
                    {"units": "degree", "long_name": "rotation angle about z"}),
        "theta_x": ("theta_x", np.asarray(params["theta_x_deg"], np.float64),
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
        e = {"chunks": chunks}
        if arr.dtype.kind in "biu":
            e["_FillValue"] = None  # keep integer codes as integers when read back
        enc[k] = e
    return ds, enc


def read_store_params(path) -> dict:
    """The parameters recorded in a study store (raises `ValueError` if `path` is not one)."""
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
    if attrs.get("store_format") != STORE_FORMAT:
        raise ValueError(f"{str(path)!r} has store format {attrs.get('store_format')!r}, "
                         f"this version writes {STORE_FORMAT}")
    return json.loads(attrs["study_params"])


def _differences(a: dict, b: dict) -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        if a.get(k) != b.get(k):
            va, vb = json.dumps(a.get(k)), json.dumps(b.get(k))
            va = va if len(va) < 60 else va[:57] + "..."
            vb = vb if len(vb) < 60 else vb[:57] + "..."
            out.append(f"{k}: store {va} vs requested {vb}")
    return out


def create_or_open_store(path, params: dict, attrs: dict | None = None):
    """Open the study store at `path` for writing, creating it if it does not exist.

    **Arguments:**

    - `path`: directory of the zarr store.
    - `params`: the study parameters (a JSON-serialisable dict, `StudyParams.to_dict()`).
    - `attrs`: extra attributes recorded at creation (version, conventions).

    **Returns:** `(group, created)`: the writable `zarr.Group` and whether it was created.

    **Raises:** `ValueError` if `path` holds something else than a study store, or a store
    of a study with other parameters (the message lists the differences).
    """
    import zarr

    path = Path(path)
    if path.exists():
        old = read_store_params(path)
        diff = _differences(old, params)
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
    ds.to_zarr(str(tmp), mode="w-", encoding=enc, zarr_format=3, consolidated=False)
    try:
        os.rename(tmp, path)  # atomic: the store appears complete or not at all
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        if path.exists():  # created concurrently by someone else: check it instead
            return create_or_open_store(path, params, attrs)
        raise
    return zarr.open_group(str(path), mode="r+"), True


def done_mask(group) -> np.ndarray:
    """Boolean array `(eps, theta_z, theta_x)`: which tasks are finished and persisted."""
    return np.asarray(group["done"][...], dtype=bool)


def write_task(group, index: tuple[int, int, int], I, left_out, fit) -> None:
    """Persist one task (all shells of one `(eps, theta_z, theta_x)`): data, then `done`.

    **Arguments:**

    - `group`: the writable store (`create_or_open_store`).
    - `index`: `(i_eps, i_theta_z, i_theta_x)`.
    - `I`, `left_out`: arrays of shape `(shells, periods + 1)`.
    - `fit`: a `mixing.TauBiasFit` of arrays of shape `(shells,)`.
    """
    from .mixing import FIT_STATUSES

    code = {s: i for i, s in enumerate(FIT_STATUSES)}
    i, j, k = index
    group["I"][i, j, k] = np.asarray(I, np.float64)
    group["left_out"][i, j, k] = np.asarray(left_out, np.int32)
    for name in ("tau", "bias", "r2", "rmse"):
        group[name][i, j, k] = np.asarray(getattr(fit, name), np.float64)
    group["fit_status"][i, j, k] = np.array([code[str(s)] for s in fit.status], np.int8)
    group["done"][i, j, k] = True  # last: the task counts as done only once all is written
    if done_mask(group).all():
        consolidate(group)


def consolidate(group_or_path) -> None:
    """Consolidate the store's metadata (one `zarr.json` that lists every array), so that
    `xarray.open_zarr` opens it without probing each array and without a warning.

    Called by `write_task` once every task is done; safe to call again (idempotent) and at
    any time: chunks are data, not metadata, so the consolidated metadata stays valid when
    tasks are written later. zarr's local store writes `zarr.json` atomically.
    """
    import warnings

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
    from .mixing import FIT_STATUSES

    return ("missing",) + tuple(FIT_STATUSES)


def open_dataset(path):
    """Open a study store as an `xarray.Dataset` (lazy).

    `fit_status` stays the int8 code (CF flags in its attributes); the decoded names are
    added as the string variable `fit_status_name` (`"missing"` for runs not done), the
    names of `mixing.TauBiasFit.status` and of the `fit_status` column of
    `study_plots.study_table`.

    **Raises:** `ValueError` if `path` is not a study store.
    """
    import xarray as xr

    read_store_params(path)
    ds = xr.open_zarr(str(path), consolidated=is_consolidated(path))
    names = np.asarray(status_names())
    codes = ds["fit_status"].values.astype(np.int64)  # small: one int8 per run
    ds["fit_status_name"] = ds["fit_status"].copy(data=names[np.clip(codes + 1, 0, None)])
    ds["fit_status_name"].attrs = {"long_name": "fit status name (decoded fit_status)"}
    return ds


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


def select(ds_or_store, eps=None, theta_z=None, theta_x=None, rbar=None, *,
           tol: float = 1e-9, nearest: bool = False):
    """Runs of a study by parameter value.

    **Arguments:**

    - `ds_or_store`: a Dataset from `open_dataset` / `study.load_study`, or a store path.
    - `eps`, `theta_z`, `theta_x`, `rbar`: a value or a list of values each (`None`: all);
      angles in degrees, as in the store. A scalar drops the dimension, a list keeps it.
    - `tol`: values must match a stored value to within `tol`; `nearest=True` takes the
      closest stored value instead.

    With a single `eps` (given as a scalar, or the only one in the store) the shells are
    indexed by `rbar`: the `shell` dimension becomes `rbar` (with `shell` kept as a
    coordinate), so the result also supports `.sel(rbar=...)`.

    **Returns:** the selected `xarray.Dataset`.

    **Raises:** `ValueError` for a value that is not in the store, or `rbar` with several
    `eps` (the shells differ per `eps`: choose one).
    """
    ds = open_dataset(ds_or_store) if isinstance(ds_or_store, str | Path) else ds_or_store
    ds = _sel_values(ds, "eps", eps, tol, nearest)
    if "eps" in ds.dims and ds.sizes["eps"] == 1:
        ds = ds.isel(eps=0)
    ds = _sel_values(ds, "theta_z", theta_z, tol, nearest)
    ds = _sel_values(ds, "theta_x", theta_x, tol, nearest)
    if "eps" in ds.dims:
        if rbar is not None:
            raise ValueError("rbar selects shells of one eps (the shells differ per eps): "
                             "give a single eps as well")
        return ds
    if "shell" in ds.dims:
        ds = ds.swap_dims(shell="rbar")
    return _sel_values(ds, "rbar", rbar, tol, nearest) if "rbar" in ds.dims else ds
