"""Scenes: declarative experiments in TOML, validated, planned and run.

A scene file describes one experiment: the tumbler (`[tumbler]`), the blinking protocol
(`[protocol]`), which parts of the physics are simulated (`[effects]`), the tracers
(`[tracers]`), the method (`[method]`) and the outputs it wants (`[outputs.*]`). Every key
is documented in `docs/SCENES.md` (generated from `SCHEMA` by `schema_reference`).

The engine computes exactly what the outputs need and nothing more:

1. `load_scene` / `parse_scene` validate the file: unknown keys (with a "did you mean"),
   wrong types, out-of-range values and contradictions (a shell in a tumbler with
   independent layer depths, an intensity without a shell, a comparison without an
   integrator, ...) raise `SceneError` (a `ValueError`) with a one-line message that names
   the file, the table and the key.
2. `plan_scene` turns the scene into a list of `Step`s, one per output, each saying what it
   computes, why, how many single-rotation maps it costs, what it keeps in memory, and
   whether it needs an integrator. An intensity-only scene streams `I(n)` (no trajectory
   is ever stored); a pattern keeps only the final positions; a Poincare section advects
   only its seed points; an exact-only scene never imports or compiles an integrator; a
   comparison runs both the exact map and the integrator.
3. `run_scene` executes the plan into a fresh temporary folder, writes `manifest.json`
   last (the scene as parsed, versions, the plan, timings, files, `"complete": true`) and
   only then moves the folder into place: a failed run leaves no output that looks
   complete.

Effects: `[effects] flowing_layer = false` replaces the model by pure solid-body rotation
of every cross-section (the bulk formulas everywhere): each rotation is a rigid rotation of
the whole ball about its axis, clockwise, by `theta`. Its exact answer is a rotation matrix;
the integrated methods integrate the bulk field `model.velocity_plane(..., layer=False)`
everywhere. Material is then carried above the free surface (`y > 0`): the rigid scene is
a full-sphere check of the integrators, not a granular flow.

Order of the rotations: `order = "xz"` (x first) is computed exactly through the
conjugation `P_xz(eps_z, eps_x, theta_z, theta_x) = S P_zx(eps_x, eps_z, theta_x, theta_z) S`
with `S: (x, y, z) -> (z, y, x)` (the model is symmetric under exchanging x and z).
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import math
import os
import shutil
import time
import tomllib
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from . import exact, guard, model, shells

__all__ = [
    "SceneError",
    "Key",
    "SCHEMA",
    "OUTPUT_KINDS",
    "Scene",
    "Step",
    "RunResult",
    "load_scene",
    "parse_scene",
    "apply_overrides",
    "plan_scene",
    "format_plan",
    "run_scene",
    "schema_reference",
    "grid_points",
    "rigid_rotate",
    "rigid_period_map",
    "rigid_rotate_integrated",
]


class SceneError(ValueError):
    """An invalid scene: the one-line message names the file, the table and the key."""


# --------------------------------------------------------------------------------------
# Schema
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Key:
    """One key of a scene table.

    - `type`: `"number"` (finite int or float), `"int"` (whole number), `"bool"`, `"str"`,
      `"choice"` (one of `choices`), `"points"` (a list of `[x, y, z]`), `"formats"` (a list
      of image formats);
    - `default`: the value when the key is absent (`None`: no default; `required` says
      whether it must be given);
    - `lo`, `hi`, `lo_open`, `hi_open`: range of numbers;
    - `only`: for `[tracers]`, the `kind`s that use the key;
    - `doc`: one line for the reference.
    """

    type: str
    doc: str
    default: Any = None
    required: bool = False
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple = ()
    only: tuple = ()


_OUT_PERIODS = "periods (default: `[protocol] periods`)"

#: The scene schema: table name -> key name -> `Key`. `""` holds the top-level keys;
#: `outputs.KIND` the parameters of each output.
SCHEMA: dict[str, dict[str, Key]] = {
    "": {
        "name": Key("str", "name of the scene and of its output folder (default: file stem)"),
        "description": Key("str", "free text, copied into the manifest", default=""),
    },
    "tumbler": {
        "eps": Key("number", "layer depth of both rotations (symmetric tumbler)",
                   lo=0.0, hi=1.0, lo_open=True, hi_open=True),
        "eps_z": Key("number", "layer depth of the z-rotation", lo=0.0, hi=1.0,
                     lo_open=True, hi_open=True),
        "eps_x": Key("number", "layer depth of the x-rotation", lo=0.0, hi=1.0,
                     lo_open=True, hi_open=True),
    },
    "protocol": {
        "theta_z_deg": Key("number", "rotation angle about z per period, degrees",
                           required=True, lo=0.0),
        "theta_x_deg": Key("number", "rotation angle about x per period, degrees",
                           required=True, lo=0.0),
        "periods": Key("int", "number of periods p", default=200, lo=0),
        "order": Key("choice", "order of the two rotations in a period",
                     default="zx", choices=("zx", "xz")),
    },
    "effects": {
        "flowing_layer": Key("bool", "simulate the flowing layer; false: pure solid-body "
                             "(rigid) rotation of the whole ball", default=True),
        "layer_depths": Key("choice", "'symmetric' (eps_z == eps_x: invariant shells) or "
                            "'independent'", default="symmetric",
                            choices=("symmetric", "independent")),
    },
    "tracers": {
        "kind": Key("choice", "tracer set", required=True, choices=("shell", "points", "grid")),
        "rbar": Key("number", "shell label Rbar in (eps, 1)", only=("shell",)),
        "N": Key("int", "bins per direction (N x N equal-area bins)", default=14, lo=1,
                 only=("shell",)),
        "M": Key("int", "tracers per bin and direction (N^2 M^2 tracers)", default=10, lo=1,
                 only=("shell",)),
        "points": Key("points", "explicit points [[x, y, z], ...] in the half ball",
                      only=("points",)),
        "n": Key("int", "lattice points per unit length / 2: spacing 2/n (cell centres)",
                 default=8, lo=1, hi=200, only=("grid",)),
        "r_max": Key("number", "keep lattice points with |p| <= r_max", default=1.0,
                     lo=0.0, hi=1.0, lo_open=True, only=("grid",)),
    },
    "method": {
        "kind": Key("choice", "how trajectories are computed", default="exact",
                    choices=("exact", "diffrax", "scipy")),
        "solver": Key("str", "diffrax solver (default 'tsit5') or scipy method "
                      "(default 'DOP853')"),
        "rtol": Key("number", "relative tolerance", default=1e-10, lo=1e-15, hi=1.0),
        "atol": Key("number", "absolute tolerance", default=1e-12, lo=0.0, hi=1.0,
                    lo_open=True),
        "events": Key("bool", "locate the layer/bulk crossings (diffrax; scipy always does)",
                      default=True),
        "dt": Key("number", "fixed step size (diffrax; needed by fixed-step solvers)",
                  lo=0.0, lo_open=True),
    },
    "outputs.intensity": {
        "periods": Key("int", _OUT_PERIODS, lo=0),
        "fit": Key("bool", "fit I(n) ~ (I(0) - bias) exp(-n/tau) + bias", default=True),
        "plot": Key("bool", "write intensity.png", default=True),
    },
    "outputs.pattern": {
        "periods": Key("int", _OUT_PERIODS, lo=0),
        "M": Key("int", "tracers per bin and direction of the picture (dense: sharp)",
                 default=40, lo=1, hi=200),
        "save_points": Key("bool", "also write the final positions (pattern.npz)",
                           default=False),
        "formats": Key("formats", "image formats", default=("png",)),
    },
    "outputs.poincare": {
        "periods": Key("int", _OUT_PERIODS, lo=1),
        "seeds": Key("int", "seed points on the shell (shell tracers only; otherwise the "
                     "tracers are the seeds)", default=16, lo=1),
        "formats": Key("formats", "image formats", default=("png",)),
    },
    "outputs.trajectories": {
        "periods": Key("int", _OUT_PERIODS, lo=0),
        "every": Key("int", "keep every k-th period (and the last)", default=1, lo=1),
    },
    "outputs.ftle": {
        "periods": Key("int", "finite time n of the FTLE (always the exact map's Jacobians, "
                       "whatever [method])", default=20, lo=1),
        "n_phi": Key("int", "grid cells in longitude (equal-area grid of the bulk zone)",
                     default=120, lo=1),
        "n_y": Key("int", "grid cells in height", default=60, lo=1),
        "threshold": Key("number", "FTLE below which a cell counts as regular (default "
                         "2 log(n)/n)", lo=0.0),
        "formats": Key("formats", "image formats", default=("png",)),
    },
    "outputs.comparison": {
        "periods": Key("int", _OUT_PERIODS, lo=1),
        "max_points": Key("int", "compare at most this many tracers (evenly spaced subset)",
                          default=200, lo=1),
        "plot": Key("bool", "write comparison.png (error against period)", default=True),
    },
}

#: The outputs a scene can ask for.
OUTPUT_KINDS = tuple(k.split(".", 1)[1] for k in SCHEMA if k.startswith("outputs."))
_TABLES = tuple(k for k in SCHEMA if k and not k.startswith("outputs.")) + ("outputs",)
_FORMATS = ("png", "pdf", "svg")


def _label(table: str) -> str:
    return f"[{table}] " if table else ""


def _suggest(name: str, known: Iterable[str]) -> str:
    """`"; did you mean 'x'?"` for a close match (ignoring case), else the list."""
    known = list(known)
    low = {k.lower(): k for k in known}
    m = difflib.get_close_matches(str(name).lower(), list(low), n=1, cutoff=0.6)
    return f"; did you mean {low[m[0]]!r}?" if m else f"; expected one of {sorted(known)}"


def _check_value(v, key: Key, where: str):
    """Validate one value against its `Key`; return the normalised value."""

    def bad(msg):
        raise SceneError(f"{where}: {msg}")

    t = key.type
    if t == "bool":
        if not isinstance(v, bool):
            bad(f"expected true or false, got {v!r}")
        return v
    if t in ("str", "choice"):
        if not isinstance(v, str):
            bad(f"expected a string, got {v!r}")
        if t == "choice" and v not in key.choices:
            m = difflib.get_close_matches(v, list(key.choices), n=1, cutoff=0.6)
            hint = f"; did you mean {m[0]!r}?" if m else ""
            bad(f"expected one of {list(key.choices)}, got {v!r}{hint}")
        return v
    if t == "formats":
        vals = [v] if isinstance(v, str) else v
        if not isinstance(vals, list) or not vals or not all(isinstance(f, str) for f in vals):
            bad(f"expected a format or a list of formats from {list(_FORMATS)}, got {v!r}")
        for f in vals:
            if f not in _FORMATS:
                bad(f"unknown image format {f!r}: expected one of {list(_FORMATS)}")
        return tuple(vals)
    if t == "points":
        try:
            p = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            bad(f"expected a list of [x, y, z] points, got {v!r}")
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            bad(f"expected a non-empty list of [x, y, z] points, got shape {p.shape}")
        try:
            model.check_points(p, name="points")
        except ValueError as e:
            bad(str(e))
        return p.tolist()
    # numbers
    if isinstance(v, bool) or not isinstance(v, int | float):
        bad(f"expected {'a whole number' if t == 'int' else 'a number'}, got {v!r}")
    if not math.isfinite(v):
        bad(f"expected a finite number, got {v!r}")
    if t == "int":
        if float(v) != int(v):
            bad(f"expected a whole number, got {v!r}")
        v = int(v)
    else:
        v = float(v)
    if key.lo is not None and (v < key.lo or (key.lo_open and v == key.lo)):
        bad(f"must be {'>' if key.lo_open else '>='} {key.lo:g}, got {v!r}")
    if key.hi is not None and (v > key.hi or (key.hi_open and v == key.hi)):
        bad(f"must be {'<' if key.hi_open else '<='} {key.hi:g}, got {v!r}")
    return v


def _check_table(raw, table: str, source: str) -> dict:
    """Check a table's keys (unknown keys, types, ranges); fill defaults."""
    spec = SCHEMA[table]
    shown = f"[{table}]" if table else "top level"
    if not isinstance(raw, dict):
        raise SceneError(f"{source}: {shown}: expected a table, got {raw!r}")
    out = {}
    for k, v in raw.items():
        if k not in spec:
            raise SceneError(f"{source}: {_label(table)}{k}: unknown key{_suggest(k, spec)}")
        out[k] = _check_value(v, spec[k], f"{source}: {_label(table)}{k}")
    for k, key in spec.items():
        if k not in out:
            if key.required:
                raise SceneError(f"{source}: {_label(table)}{k}: missing (required)")
            if key.default is not None:
                out[k] = key.default
    return out


# --------------------------------------------------------------------------------------
# Scene
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Scene:
    """A validated scene (`data`: the tables as parsed, with defaults filled in).

    Derived, ready-to-use values: `eps_z`, `eps_x` (`None` without a flowing layer),
    `theta_z`, `theta_x` (radians), `periods`, `order`, `flowing_layer`, `symmetric`.
    """

    name: str
    source: str
    data: dict

    def __getitem__(self, table: str) -> dict:
        return self.data[table]

    @property
    def outputs(self) -> dict:
        return self.data["outputs"]

    @property
    def flowing_layer(self) -> bool:
        return self.data["effects"]["flowing_layer"]

    @property
    def symmetric(self) -> bool:
        return self.data["effects"]["layer_depths"] == "symmetric"

    @property
    def eps_z(self) -> float | None:
        return self.data["tumbler"].get("eps_z")

    @property
    def eps_x(self) -> float | None:
        return self.data["tumbler"].get("eps_x")

    @property
    def theta_z(self) -> float:
        return float(np.deg2rad(self.data["protocol"]["theta_z_deg"]))

    @property
    def theta_x(self) -> float:
        return float(np.deg2rad(self.data["protocol"]["theta_x_deg"]))

    @property
    def periods(self) -> int:
        return self.data["protocol"]["periods"]

    @property
    def order(self) -> str:
        return self.data["protocol"]["order"]

    @property
    def method(self) -> dict:
        return self.data["method"]

    @property
    def tracers(self) -> dict:
        return self.data["tracers"]

    def as_dict(self) -> dict:
        """The scene as parsed, as plain JSON-able data (top-level keys and tables, defaults
        filled in): what the manifest records."""
        d = {k: v for k, v in self.data.items() if k}
        return json.loads(json.dumps({**self.data[""], **d}))


def load_scene(path, overrides: Sequence[str] = ()) -> Scene:
    """Read, override and validate a scene file.

    **Arguments:**

    - `path`: a TOML scene file.
    - `overrides`: `"table.key=value"` strings (the CLI's `--set`), applied before
      validation; `value` is read as a TOML value (`5`, `1e-8`, `true`, `"dopri8"`, `[1, 2]`),
      or as a string if it is not one (`method.kind=diffrax`).

    **Returns:** a `Scene`. **Raises:** `SceneError` with a one-line message.
    """
    path = Path(path)
    source = path.name
    try:
        text = path.read_text()
    except OSError as e:
        raise SceneError(f"{path}: cannot read the scene file ({e.strerror})") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{source}: invalid TOML: {e}") from None
    raw = apply_overrides(raw, overrides, source)
    return parse_scene(raw, source=source, default_name=path.stem)


def apply_overrides(raw: dict, overrides: Sequence[str], source: str = "scene") -> dict:
    """Return a copy of the raw scene tables with `"table.key=value"` overrides applied
    (`outputs.intensity.periods=5` reaches a nested table; see `load_scene`)."""
    data = json.loads(json.dumps(raw))
    for item in overrides:
        if "=" not in item:
            raise SceneError(f"{source}: --set {item!r}: expected 'table.key=value'")
        path, text = item.split("=", 1)
        parts = [p.strip() for p in path.strip().split(".")]
        if not all(parts):
            raise SceneError(f"{source}: --set {item!r}: expected 'table.key=value'")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        node = data
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise SceneError(f"{source}: --set {item!r}: {p!r} is not a table")
            node = nxt
        node[parts[-1]] = value
    return data


def parse_scene(raw: dict, source: str = "scene", default_name: str = "scene") -> Scene:
    """Validate raw scene tables (as read from TOML) and return a `Scene`.

    Checks, in order: unknown tables and keys (with a suggestion), types and ranges of
    every value, required keys, then the contradictions between tables (see
    `docs/SCENES.md`). **Raises:** `SceneError`.
    """
    if not isinstance(raw, dict):
        raise SceneError(f"{source}: expected TOML tables, got {type(raw).__name__}")
    top = {k: v for k, v in raw.items() if not isinstance(v, dict)}
    for k in raw:
        if isinstance(raw[k], dict) and k not in _TABLES:
            raise SceneError(f"{source}: [{k}]: unknown table{_suggest(k, _TABLES)}")
    for k in top:
        if k in _TABLES:
            raise SceneError(f"{source}: {k}: expected a table [{k}], got {top[k]!r}")
    if "protocol" not in raw:
        raise SceneError(f"{source}: [protocol]: missing table (theta_z_deg, theta_x_deg, "
                         "periods)")
    data: dict[str, Any] = {"": _check_table(top, "", source)}
    for t in ("tumbler", "protocol", "effects", "method"):
        data[t] = _check_table(raw.get(t, {}), t, source)
    if "tracers" not in raw:
        raise SceneError(f"{source}: [tracers]: missing table (kind = 'shell', 'points' "
                         "or 'grid')")
    data["tracers"] = _check_table(raw["tracers"], "tracers", source)
    outs = raw.get("outputs", {})
    if not isinstance(outs, dict):
        raise SceneError(f"{source}: [outputs]: expected a table, got {outs!r}")
    data["outputs"] = {}
    for k, v in outs.items():
        if k not in OUTPUT_KINDS:
            raise SceneError(f"{source}: [outputs.{k}]: unknown output"
                             f"{_suggest(k, OUTPUT_KINDS)}")
        if v is True:
            v = {}
        elif v is False:
            continue
        data["outputs"][k] = _check_table(v, f"outputs.{k}", source)
    if not data["outputs"]:
        raise SceneError(f"{source}: [outputs]: no output requested: add one of "
                         f"{', '.join(f'[outputs.{k}]' for k in OUTPUT_KINDS)}")
    given = {t: set(raw.get(t, {})) for t in ("tumbler", "protocol", "effects", "method",
                                                 "tracers")}
    given.update({f"outputs.{k}": set(v) for k, v in outs.items() if isinstance(v, dict)})
    _check_consistency(data, given, source)
    name = data[""].get("name", default_name)
    if not name or any(c in name for c in '/\\:*?"<>|') or name.startswith("."):
        raise SceneError(f"{source}: name: {name!r} is not usable as a folder name")
    data[""]["name"] = name
    return Scene(name=name, source=source, data=data)


def _check_consistency(d: dict, given: dict, source: str) -> None:
    """Contradictions between tables (`given`: the keys the file gave, per table)."""

    def _given(table):
        return given.get(table, set())

    def err(where, msg):
        raise SceneError(f"{source}: {where}: {msg}")

    tum, eff, tr, met, outs = d["tumbler"], d["effects"], d["tracers"], d["method"], d["outputs"]
    proto = d["protocol"]
    # tumbler / effects
    if eff["flowing_layer"]:
        if "eps" in tum and ("eps_z" in tum or "eps_x" in tum):
            err("[tumbler] eps", "give either eps (both rotations) or eps_z and eps_x, not both")
        if eff["layer_depths"] == "symmetric":
            if "eps" in tum:
                tum["eps_z"] = tum["eps_x"] = tum.pop("eps")
            elif "eps_z" in tum and "eps_x" in tum:
                if tum["eps_z"] != tum["eps_x"]:
                    err("[tumbler] eps_x", f"[effects] layer_depths = 'symmetric' needs eps_z "
                        f"== eps_x, got {tum['eps_z']!r} and {tum['eps_x']!r} (set "
                        "layer_depths = 'independent')")
            elif "eps_z" in tum or "eps_x" in tum:
                one = "eps_x" if "eps_z" in tum else "eps_z"
                err(f"[tumbler] {one}", "missing: give eps (both rotations) or both eps_z "
                    "and eps_x")
            else:
                err("[tumbler] eps", "missing: the layer depth (eps, or eps_z and eps_x)")
        else:
            if "eps" in tum:
                err("[tumbler] eps", "[effects] layer_depths = 'independent' needs eps_z and "
                    "eps_x, not eps")
            for k in ("eps_z", "eps_x"):
                if k not in tum:
                    err(f"[tumbler] {k}", "missing: [effects] layer_depths = 'independent' "
                        "needs both eps_z and eps_x")
    else:
        if "layer_depths" in _given("effects"):
            err("[effects] layer_depths", "has no meaning without the flowing layer "
                "(flowing_layer = false)")
        tum.clear()  # no layer: the depths play no part (documented)
    # tracers
    kind = tr["kind"]
    for k in list(tr):
        key = SCHEMA["tracers"][k]
        if key.only and kind not in key.only:
            if k in _given("tracers"):
                err(f"[tracers] {k}", f"only used with kind = {key.only[0]!r} (kind is "
                    f"{kind!r})")
            del tr[k]
    if kind == "shell":
        if not eff["flowing_layer"]:
            err("[tracers] kind", "'shell' needs the flowing layer (the shell's bulk zone and "
                "bins are defined by it); [effects] flowing_layer = false")
        if eff["layer_depths"] != "symmetric":
            err("[tracers] kind", "invariant shells exist only for symmetric layer depths "
                "([effects] layer_depths = 'independent')")
        if "rbar" not in tr:
            err("[tracers] rbar", "missing (required with kind = 'shell')")
        e = tum["eps_z"]
        if not (e < tr["rbar"] < 1.0):
            err("[tracers] rbar", f"must lie in (eps, 1) = ({e:g}, 1), got {tr['rbar']!r}")
    elif kind == "points" and "points" not in tr:
        err("[tracers] points", "missing (required with kind = 'points')")
    elif kind == "grid" and len(grid_points(tr["n"], tr["r_max"])) == 0:
        err("[tracers] n", f"the lattice of spacing 2/{tr['n']} has no point with |p| <= "
            f"{tr['r_max']:g}")
    # method
    mk = met["kind"]
    given_m = _given("method")
    if mk == "exact":
        for k in ("solver", "rtol", "atol", "events", "dt"):
            if k in given_m:
                err(f"[method] {k}", "only used with kind = 'diffrax' or 'scipy' (kind is "
                    "'exact')")
        for k in ("rtol", "atol", "events"):
            met.pop(k, None)
    elif mk == "diffrax":
        from . import integrate

        met.setdefault("solver", "tsit5")
        if met["solver"] not in integrate.SOLVERS:
            err("[method] solver", f"unknown diffrax solver {met['solver']!r}"
                f"{_suggest(met['solver'], integrate.SOLVERS)}")
        if met["solver"] in integrate.FIXED_STEP_SOLVERS and "dt" not in met:
            err("[method] dt", f"missing: solver {met['solver']!r} has no error estimate and "
                "needs a fixed step dt")
    else:
        from . import reference

        met.setdefault("solver", "DOP853")
        if met["solver"] not in reference.METHODS:
            err("[method] solver", f"unknown scipy method {met['solver']!r}"
                f"{_suggest(met['solver'], reference.METHODS)}")
        if "events" in given_m and not met["events"]:
            err("[method] events", "the scipy reference always locates the crossings "
                "(events = false is diffrax only)")
        if "dt" in given_m:
            err("[method] dt", "the scipy reference has no fixed-step mode (dt is diffrax "
                "only)")
    # outputs
    for o in ("intensity", "pattern", "ftle"):
        if o in outs and kind != "shell":
            err(f"[outputs.{o}]", f"needs shell tracers ([tracers] kind = 'shell'), got "
                f"{kind!r}")
    if "poincare" in outs and kind != "shell" and "seeds" in _given("outputs.poincare"):
        err("[outputs.poincare] seeds", "only with shell tracers (with points or grid "
            "tracers, the tracers are the seeds)")
    if "poincare" in outs and kind != "shell":
        outs["poincare"].pop("seeds", None)
    if "comparison" in outs and mk == "exact":
        err("[outputs.comparison]", "compares the exact answer with an integrator: set "
            "[method] kind = 'diffrax' or 'scipy'")
    for o, spec in outs.items():
        spec.setdefault("periods", proto["periods"])
        lo = SCHEMA[f"outputs.{o}"]["periods"].lo
        if spec["periods"] < lo:
            src = "here" if "periods" in _given(f"outputs.{o}") else "[protocol] periods"
            err(f"[outputs.{o}] periods", f"must be >= {lo:g}, got {spec['periods']} (from "
                f"{src})")


# --------------------------------------------------------------------------------------
# Tracers
# --------------------------------------------------------------------------------------


def grid_points(n: int, r_max: float = 1.0) -> np.ndarray:
    """Cell centres of a cubic lattice of spacing `2/n` over `[-1, 1] x [-1, 0] x [-1, 1]`,
    kept where `|p| <= r_max` (points of the half ball, never on `y = 0`).

    **Returns:** float64 array of shape `(K, 3)`.
    """
    h = 2.0 / n
    c = -1.0 + h * (np.arange(n) + 0.5)
    X, Y, Z = np.meshgrid(c, c[c < 0], c, indexing="ij")
    p = np.stack((X.ravel(), Y.ravel(), Z.ravel()), axis=-1)
    return p[np.linalg.norm(p, axis=-1) <= r_max]


def _n_tracers(scene: Scene) -> int:
    tr = scene.tracers
    if tr["kind"] == "shell":
        return tr["N"] ** 2 * tr["M"] ** 2
    if tr["kind"] == "points":
        return len(tr["points"])
    return len(grid_points(tr["n"], tr["r_max"]))


def _tracer_points(scene: Scene):
    """`(points, gray)` of the scene's tracers (`gray` is `None` except for a shell)."""
    tr = scene.tracers
    if tr["kind"] == "shell":
        pts, gray = shells.seed_tracers(tr["rbar"], scene.eps_z, tr["N"], tr["M"])
        return np.asarray(pts), np.asarray(gray)
    if tr["kind"] == "points":
        return np.asarray(tr["points"], dtype=np.float64), None
    return grid_points(tr["n"], tr["r_max"]), None


# --------------------------------------------------------------------------------------
# Solid-body rotation (flowing layer off)
# --------------------------------------------------------------------------------------


def rigid_rotate(points, axis: str, theta):
    """Solid-body rotation about `axis` by `theta` (clockwise, as the model's bulk):
    the exact answer of the flow with no flowing layer.

    About z: `x' = x cos(theta) + y sin(theta)`, `y' = -x sin(theta) + y cos(theta)`;
    about x the same with x and z exchanged. Any point of the ball (also `y > 0`).

    **Returns:** NumPy float64 array, same shape as `points`.
    """
    model.check_axis(axis)
    p = np.asarray(points, dtype=np.float64)
    u, y, w = model.to_plane(p, axis)
    c, s = np.cos(theta), np.sin(theta)
    return np.asarray(model.from_plane(u * c + y * s, -u * s + y * c, w, axis))


def rigid_period_map(points, theta_z, theta_x, periods: int = 1, order: str = "zx"):
    """`periods` periods of solid-body rotations (about z by `theta_z` and about x by
    `theta_x`, in `order`), exact (rotation matrices). **Returns:** NumPy array."""
    p = np.asarray(points, dtype=np.float64)
    rots = [("z", theta_z), ("x", theta_x)][:: 1 if order == "zx" else -1]
    for _ in range(int(periods)):
        for axis, th in rots:
            p = rigid_rotate(p, axis, th)
    return p


def _bulk_field(t, s, w):
    u, y = s
    du, dy, _ = model.velocity_plane(u, y, w, 0.5, layer=False)  # eps unused in the bulk
    return du, dy


@functools.partial(jax.jit, static_argnames=("solver", "adaptive"))
def _rigid_diffrax_jit(u, y, w, theta, rtol, atol, dt, solver, adaptive):
    import diffrax

    cls = getattr(diffrax, solver.capitalize())
    ctrl = diffrax.PIDController(rtol=rtol, atol=atol) if adaptive else diffrax.ConstantStepSize()

    def one(u0, y0, w0):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(_bulk_field), cls(), 0.0, theta, None if adaptive else dt,
            (u0, y0), args=w0, stepsize_controller=ctrl, max_steps=100_000,
            saveat=diffrax.SaveAt(t1=True))
        return sol.ys[0][-1], sol.ys[1][-1], sol.result == diffrax.RESULTS.successful

    return jax.vmap(one)(u, y, w)


def rigid_rotate_integrated(points, axis: str, theta, *, backend: str = "diffrax",
                            solver: str | None = None, rtol=1e-13, atol=1e-15, dt=None):
    """Integrate the bulk field `model.velocity_plane(..., layer=False)` everywhere (no
    flowing layer) through a rotation about `axis` by `theta`.

    **Arguments:** points `(..., 3)` of the ball; `backend` `"diffrax"` (solver default
    `"dopri8"`, one adaptive solve per point, vmapped; `dt` for a fixed step) or `"scipy"`
    (`solve_ivp`, method default `"DOP853"`, all points as one vectorised system).

    **Returns:** NumPy float64 array, same shape. **Raises:** `RuntimeError` if a solve fails.
    """
    model.check_axis(axis)
    p = np.asarray(points, dtype=np.float64)
    flat = p.reshape(-1, 3)
    u, y, w = model.to_plane(flat, axis)
    if backend == "diffrax":
        import jax.numpy as jnp

        f = jnp.float64
        u1, y1, ok = _rigid_diffrax_jit(
            jnp.asarray(u), jnp.asarray(y), jnp.asarray(w), f(theta), f(rtol), f(atol),
            f(1.0 if dt is None else dt), solver=solver or "dopri8", adaptive=dt is None)
        if not np.all(np.asarray(ok)):
            raise RuntimeError(f"diffrax {solver}: solid-body rotation failed for "
                               f"{int(np.sum(~np.asarray(ok)))} points")
        u1, y1 = np.asarray(u1), np.asarray(y1)
    elif backend == "scipy":
        from scipy.integrate import solve_ivp

        n = len(flat)

        def rhs(t, s):
            du, dy, _ = model.velocity_plane(s[:n], s[n:], w, 0.5, layer=False)
            return np.concatenate([du, dy])

        sol = solve_ivp(rhs, (0.0, float(theta)), np.concatenate([u, y]),
                        method=solver or "DOP853", rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(f"scipy {solver}: solid-body rotation failed: {sol.message}")
        u1, y1 = sol.y[:n, -1], sol.y[n:, -1]
    else:
        raise ValueError(f"unknown backend {backend!r}: expected 'diffrax' or 'scipy'")
    return np.asarray(model.from_plane(u1, y1, w, axis)).reshape(p.shape)


# --------------------------------------------------------------------------------------
# The engine: how the scene's points are advanced
# --------------------------------------------------------------------------------------


def _swap(p):
    """`S: (x, y, z) -> (z, y, x)` (an involution)."""
    return np.asarray(p)[..., ::-1]


class _Engine:
    """Advances points with the scene's method, effects and order of rotations.

    Counts the work it does (`maps`: single-rotation maps of one point).
    """

    def __init__(self, scene: Scene):
        self.scene = scene
        self.kind = scene.method["kind"]
        self.rigid = not scene.flowing_layer
        self.order = scene.order
        self.maps = 0
        ez, ex, tz, tx = scene.eps_z, scene.eps_x, scene.theta_z, scene.theta_x
        # z-first protocol parameters; x-first runs the z-first map conjugated by S
        self.zx = (ez, ex, tz, tx) if self.order == "zx" else (ex, ez, tx, tz)

    def _opts(self):
        m = self.scene.method
        if self.kind == "diffrax":
            o = dict(solver=m["solver"], rtol=m["rtol"], atol=m["atol"], events=m["events"])
            if "dt" in m:
                o["dt"] = m["dt"]
            return o
        return dict(method=m["solver"], rtol=m["rtol"], atol=m["atol"])

    def _zx(self, p, k):
        """`k` z-first periods with the method (no conjugation)."""
        ez, ex, tz, tx = self.zx
        if self.rigid:
            if self.kind == "exact":
                return rigid_period_map(p, tz, tx, k)
            m = self.scene.method
            for _ in range(k):
                for axis, th in (("z", tz), ("x", tx)):
                    p = rigid_rotate_integrated(p, axis, th, backend=self.kind,
                                                solver=m["solver"], rtol=m["rtol"],
                                                atol=m["atol"], dt=m.get("dt"))
            return p
        if self.kind == "exact":
            return np.asarray(exact.period_map(p, ez, ex, tz, tx, k))
        if self.kind == "diffrax":
            from . import integrate

            return np.asarray(integrate.period_map(p, ez, ex, tz, tx, k, **self._opts()))
        from . import reference

        return np.asarray(reference.period_map(p, ez, ex, tz, tx, k, **self._opts()))

    def advance(self, points, periods: int) -> np.ndarray:
        """The points after `periods` periods (only the final positions are kept)."""
        p = np.asarray(points, dtype=np.float64)
        self.maps += 2 * int(periods) * (p.size // 3)
        if periods == 0:
            return p.copy()
        if self.order == "zx":
            return self._zx(p, periods)
        return _swap(self._zx(_swap(p), periods))

    def trajectory(self, points, periods: int, every: int = 1):
        """Stroboscopic positions after periods `0, every, 2*every, ..., periods`.

        **Returns:** `(ns, positions)`: the period numbers and an array `(K, n, 3)`.
        """
        p = np.asarray(points, dtype=np.float64)
        ns = list(range(0, periods + 1, every))
        if ns[-1] != periods:
            ns.append(periods)
        if every == 1 and not self.rigid and self.kind == "exact":
            self.maps += 2 * periods * (p.size // 3)
            ez, ex, tz, tx = self.zx
            q = p if self.order == "zx" else _swap(p)
            t = np.asarray(exact.trajectory(q, ez, ex, tz, tx, periods))
            return np.asarray(ns), (t if self.order == "zx" else _swap(t))
        out = [p]
        for a, b in zip(ns[:-1], ns[1:], strict=True):
            out.append(self.advance(out[-1], b - a))
        return np.asarray(ns), np.stack(out)

    def describe(self) -> str:
        m = self.scene.method
        if self.kind == "exact":
            what = "rigid rotation (rotation matrices)" if self.rigid else "exact map"
        else:
            opts = f"{m['solver']} rtol={m['rtol']:g} atol={m['atol']:g}"
            if "dt" in m:
                opts += f" dt={m['dt']:g}"
            if self.kind == "diffrax" and not self.rigid:
                opts += f" events={'on' if m['events'] else 'off'}"
            what = f"{self.kind} {opts}" + (" (bulk field everywhere)" if self.rigid else "")
        return what + ("" if self.order == "zx" else ", x-rotation first")


# --------------------------------------------------------------------------------------
# Planner
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Step:
    """One step of a plan: what it computes, why, at what cost, and what it keeps.

    - `name`: the output it produces (`"intensity"`, `"pattern"`, ...);
    - `computes`, `why`: one line each;
    - `method`: how points are advanced (`"exact map"`, `"diffrax tsit5 ..."`, ...);
    - `points`, `periods`: points advanced and periods;
    - `maps`: single-rotation maps of one point (the cost; a comparison counts both
      methods);
    - `stores`: what is kept in memory;
    - `integrator`: whether the step runs a numerical integrator;
    - `files`: the files it writes;
    - `memory`: bytes of the step's largest buffers (an upper estimate: positions with the
      temporaries of the map, kept trajectories, curves).
    """

    name: str
    computes: str
    why: str
    method: str
    points: int
    periods: int
    maps: int
    stores: str
    integrator: bool
    files: tuple[str, ...]
    memory: int = 0

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _mem_points(n: int) -> int:
    """Bytes of `n` positions with the temporaries of a batched map (~8 copies)."""
    return int(n) * 3 * 8 * 8


def plan_scene(scene: Scene) -> list[Step]:
    """The steps that compute the scene's outputs, and only those (see `Step`)."""
    eng = _Engine(scene)
    how = eng.describe()
    integ = eng.kind != "exact"
    tr = scene.tracers
    n_tr = _n_tracers(scene)
    steps = []
    o = scene.outputs
    if "intensity" in o:
        s = o["intensity"]
        p, N, M = s["periods"], tr["N"], tr["M"]
        files = ("intensity.csv",) + (("intensity_fit.json",) if s["fit"] else ()) + (
            ("intensity.png",) if s["plot"] else ())
        steps.append(Step(
            "intensity", f"I(n), n = 0..{p}, on shell Rbar = {tr['rbar']:g} ({N}x{N} bins, "
            f"{M}x{M} tracers per bin)" + (" and its tau-bias fit" if s["fit"] else ""),
            "[outputs.intensity]", how, n_tr, p, 2 * n_tr * p,
            "I(n) and the left-out count per period; positions of the current period only "
            "(streamed, no trajectory)", integ, files,
            _mem_points(n_tr) + (p + 1) * (16 if eng.kind == "exact" and eng.order == "zx"
                                           and not eng.rigid else 80)))
    if "pattern" in o:
        s = o["pattern"]
        n_p = tr["N"] ** 2 * s["M"] ** 2
        steps.append(Step(
            "pattern", f"mixing pattern after {s['periods']} periods ({n_p} tracers, "
            f"M = {s['M']})", "[outputs.pattern]", how, n_p, s["periods"],
            2 * n_p * s["periods"], "final positions only",
            integ, tuple(f"pattern.{f}" for f in s["formats"])
            + (("pattern.npz",) if s["save_points"] else ()), _mem_points(n_p)))
    if "poincare" in o:
        s = o["poincare"]
        n_s = s.get("seeds", n_tr)
        seeds = f"{n_s} seeds on the shell" if tr["kind"] == "shell" else f"{n_s} tracers"
        steps.append(Step(
            "poincare", f"Poincare section: {seeds}, {s['periods']} periods",
            "[outputs.poincare]", how, n_s, s["periods"], 2 * n_s * s["periods"],
            f"the seeds' iterates ({s['periods'] + 1} x {n_s} x 3); no other tracer is "
            "advanced", integ, ("poincare.npz",) + tuple(f"poincare.{f}" for f in s["formats"]),
            _mem_points(n_s) + 2 * (s["periods"] + 1) * n_s * 24))
    if "trajectories" in o:
        s = o["trajectories"]
        k = len(range(0, s["periods"] + 1, s["every"])) + (s["periods"] % s["every"] != 0)
        steps.append(Step(
            "trajectories", f"positions of {n_tr} tracers every {s['every']} period(s), "
            f"0..{s['periods']}", "[outputs.trajectories]", how, n_tr, s["periods"],
            2 * n_tr * s["periods"], f"{k} x {n_tr} x 3 positions", integ,
            ("trajectories.npz",), _mem_points(n_tr) + (s["periods"] + 1 + k) * n_tr * 24))
    if "ftle" in o:
        s = o["ftle"]
        n_f = s["n_phi"] * s["n_y"]
        steps.append(Step(
            "ftle", f"FTLE after {s['periods']} periods on a {s['n_phi']} x {s['n_y']} "
            f"equal-area grid of shell Rbar = {tr['rbar']:g}, and its regular fraction",
            "[outputs.ftle]", "exact map, Jacobians by forward-mode autodiff "
            "(dynamics.ftle_field)", n_f, s["periods"], 2 * n_f * s["periods"],
            "the FTLE field (n_y x n_phi)", False,
            ("ftle.npz",) + tuple(f"ftle.{f}" for f in s["formats"]), n_f * 8 * 64))
    if "comparison" in o:
        s = o["comparison"]
        n_c = min(n_tr, s["max_points"])
        runs = 2 if scene.flowing_layer else 1  # per-rotation + per-period integrations
        ref = "rigid rotation (rotation matrices)" if not scene.flowing_layer else "exact map"
        steps.append(Step(
            "comparison", f"{ref} vs {how}: errors after each period"
            + (" and of each rotation, crossing counts, cost" if scene.flowing_layer else ""),
            "[outputs.comparison]", f"{ref} + {how}", n_c, s["periods"],
            2 * n_c * s["periods"] * (1 + runs), "errors per rotation/period and point", True,
            ("comparison.json", "comparison.txt") + (("comparison.png",) if s["plot"] else ()),
            _mem_points(n_c) + 2 * s["periods"] * n_c * 8 * 4))
    return steps


def format_plan(scene: Scene, steps: Sequence[Step]) -> str:
    """The plan as text (what `tumbler-ode run --dry-run` prints)."""
    s = scene
    head = (f"scene {s.name!r} ({s.source}): theta_z = {s['protocol']['theta_z_deg']:g} deg, "
            f"theta_x = {s['protocol']['theta_x_deg']:g} deg, ")
    if s.flowing_layer:
        head += (f"eps = {s.eps_z:g}" if s.symmetric else
                 f"eps_z = {s.eps_z:g}, eps_x = {s.eps_x:g}")
    else:
        head += "no flowing layer (solid-body rotation)"
    lines = [head, f"plan: {len(steps)} step(s)"]
    for i, st in enumerate(steps, 1):
        lines += [
            f"  {i}. {st.name}: {st.computes}",
            f"     method: {st.method}; {st.points} points x {st.periods} periods = "
            f"{st.maps:.3g} maps" + ("; integrator" if st.integrator else ""),
            f"     keeps: {st.stores} (~{guard.format_bytes(st.memory)})",
            f"     writes: {', '.join(st.files)}",
        ]
    total = sum(st.maps for st in steps)
    uses = any(st.integrator for st in steps)
    lines.append(f"total: {total:.3g} single-rotation maps; "
                 + ("an integrator is used" if uses else "no integrator is built")
                 + "; then manifest.json")
    lines.append(estimate_plan(scene, steps).text())
    return "\n".join(lines)


def estimate_plan(scene: Scene, steps: Sequence[Step]):
    """The cost of a plan (`guard.Estimate`): its maps, the largest step's buffers (steps
    run one after another) and the time at the stated rate of the scene's method."""
    from . import guard

    kind = scene.method["kind"]
    big = max(steps, key=lambda st: st.memory) if steps else None
    return guard.Estimate(maps=float(sum(st.maps for st in steps)),
                          memory=float(big.memory if big else 0),
                          method=kind if kind in guard.RATES else "exact",
                          what=f"step {big.name}: {big.stores}" if big else "")


# --------------------------------------------------------------------------------------
# Runner
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RunResult:
    """Where a run wrote its outputs, and its manifest (as written)."""

    directory: Path
    files: tuple[str, ...]
    manifest: dict


def _title(scene: Scene, what: str, n) -> str:
    """`"<scene>, <what>: θz = .., θx = .., R̄ = .., ε = .., n = .."` (`plotting.param_title`)."""
    from . import plotting

    tr = scene.tracers
    rbar = tr.get("rbar") if tr.get("kind") == "shell" else None
    eps_z = scene.eps_z if scene.flowing_layer else None
    eps_x = scene.eps_x if scene.flowing_layer else None
    return plotting.param_title(scene.theta_z, scene.theta_x, rbar, eps_z, n, eps_x=eps_x,
                                prefix=f"{scene.name}, {what}")


def _save_fig(fig, tmp: Path, stem: str, formats) -> list[str]:
    from . import plotting

    return [p.name for p in plotting.save_figure(fig, tmp / stem, formats=tuple(formats))]


def _run_intensity(scene, step, eng, tmp):
    from . import mixing

    s, tr = scene.outputs["intensity"], scene.tracers
    rbar, eps, N, M, p = tr["rbar"], scene.eps_z, tr["N"], tr["M"], s["periods"]
    if eng.kind == "exact" and not eng.rigid and eng.order == "zx":
        c = mixing.intensity_curve(scene.theta_z, scene.theta_x, rbar, eps, periods=p, N=N, M=M)
        eng.maps += 2 * p * N * N * M * M
        I, left = np.asarray(c.I), np.asarray(c.left_out)
    else:  # stream period by period through the scene's method
        pts, gray = _tracer_points(scene)
        I, left = [], []
        for n in range(p + 1):
            if n:
                pts = eng.advance(pts, 1)
            i_n, l_n = _intensity_left(pts, gray, rbar, eps, N)
            I.append(float(i_n))
            left.append(int(l_n))
        I, left = np.asarray(I), np.asarray(left)
    files = ["intensity.csv"]
    np.savetxt(tmp / "intensity.csv", np.column_stack([np.arange(p + 1), I, left]),
               delimiter=",", header="n,I,left_out", comments="", fmt=["%d", "%.17g", "%d"])
    summary = {"I_first": float(I[0]), "I_last": float(I[-1]),
               "left_out_max": int(left.max()), "tracers": N * N * M * M}
    fit = None
    if s["fit"]:
        fit = mixing.fit_tau_bias(I)
        summary["fit"] = fit._asdict()
        (tmp / "intensity_fit.json").write_text(json.dumps(fit._asdict(), indent=2) + "\n")
        files.append("intensity_fit.json")
    if s["plot"]:
        import matplotlib.pyplot as plt

        from . import plotting

        fig, ax = plt.subplots(figsize=(5.6, 4.2), constrained_layout=True)
        title = _title(scene, r"$\mathcal{I}(n)$", f"0..{p}")
        if fit is not None:
            plotting.plot_intensity(ax, I, fit, M=M, title=title)
        else:
            ax.plot(np.arange(p + 1), I, "o", ms=2.2, mfc="none", color="k")
            ax.set_xlabel("period $n$")
            ax.set_ylabel(r"$\mathcal{I}$")
            plotting.integer_ticks(ax.xaxis)
            ax.set_title(title, fontsize=8)
        files += _save_fig(fig, tmp, "intensity", ("png",))
    return files, summary


@functools.cache
def _intensity_left_fn():
    import jax

    from . import mixing

    def f(pts, gray, rbar, eps, N):
        return mixing.intensity(pts, gray, rbar, eps, N), mixing.bin_counts(
            pts, gray, rbar, eps, N)[2]

    return jax.jit(f, static_argnames=("N",))


def _intensity_left(pts, gray, rbar, eps, N):
    return _intensity_left_fn()(pts, gray, rbar, eps, N)


def _run_pattern(scene, step, eng, tmp):
    import matplotlib.pyplot as plt

    from . import plotting

    s, tr = scene.outputs["pattern"], scene.tracers
    rbar, eps = tr["rbar"], scene.eps_z
    pts, gray = shells.seed_tracers(rbar, eps, tr["N"], s["M"])
    final = eng.advance(np.asarray(pts), s["periods"])
    fig, ax = plt.subplots(figsize=(5.4, 4.6), constrained_layout=True)
    left = plotting.plot_pattern(ax, final, np.asarray(gray), rbar, eps,
                                 title=_title(scene, "pattern", s["periods"]))
    files = _save_fig(fig, tmp, "pattern", s["formats"])
    if s["save_points"]:
        np.savez_compressed(tmp / "pattern.npz", points=final, gray=np.asarray(gray))
        files.append("pattern.npz")
    return files, {"tracers": len(final), "left_out": left}


def _run_poincare(scene, step, eng, tmp):
    import matplotlib.pyplot as plt

    s, tr = scene.outputs["poincare"], scene.tracers
    if tr["kind"] == "shell":
        from . import plotting

        seeds = plotting.poincare_seeds(tr["rbar"], scene.eps_z, s["seeds"])
    else:
        seeds, _ = _tracer_points(scene)
    ns, it = eng.trajectory(seeds, s["periods"])
    np.savez_compressed(tmp / "poincare.npz", periods=ns, iterates=it)
    if tr["kind"] == "shell":
        fig, ax = plt.subplots(figsize=(4.8, 4.8), constrained_layout=True)
        plotting.plot_poincare(ax, it, tr["rbar"], scene.eps_z,
                               title=_title(scene, f"Poincaré, {len(seeds)} seeds",
                                            f"0..{s['periods']}"))
    else:
        fig, axs = plt.subplots(1, 2, figsize=(8.0, 4.0), constrained_layout=True)
        for ax, (a, b, la, lb) in zip(axs, ((0, 2, "x", "z"), (0, 1, "x", "y")), strict=True):
            for k in range(it.shape[1]):
                ax.plot(it[:, k, a], it[:, k, b], ".", ms=1.0)
            ax.set_aspect("equal")
            ax.set_xlabel(la)
            ax.set_ylabel(lb)
        fig.suptitle(_title(scene, f"Poincaré, {len(seeds)} seeds", f"0..{s['periods']}"),
                     fontsize=9)
    files = ["poincare.npz"] + _save_fig(fig, tmp, "poincare", s["formats"])
    return files, {"seeds": len(seeds), "iterates": int(it.shape[0])}


def _run_trajectories(scene, step, eng, tmp):
    s = scene.outputs["trajectories"]
    pts, gray = _tracer_points(scene)
    ns, traj = eng.trajectory(pts, s["periods"], s["every"])
    extra = {} if gray is None else {"gray": gray}
    np.savez_compressed(tmp / "trajectories.npz", periods=ns, points=traj, **extra)
    return ["trajectories.npz"], {"shape": list(traj.shape)}


def _run_ftle(scene, step, eng, tmp):
    import matplotlib.pyplot as plt

    from . import dynamics

    s, tr = scene.outputs["ftle"], scene.tracers
    rbar, eps, n = tr["rbar"], scene.eps_z, s["periods"]
    f = dynamics.ftle_field(rbar, eps, scene.theta_z, scene.theta_x, n, s["n_phi"], s["n_y"])
    thr = s.get("threshold", 2.0 * np.log(n) / n if n > 1 else 0.0)
    regular = float(np.mean(f.ftle < thr))
    np.savez_compressed(tmp / "ftle.npz", phi=f.phi, y=f.y, ftle=f.ftle, threshold=thr)
    from . import plotting

    fig, ax = plt.subplots(figsize=(5.4, 4.8), constrained_layout=True)
    plotting.plot_ftle(ax, f, title=_title(scene, "FTLE", n)
                       + f"\nregular fraction {regular:.3f} (FTLE < {thr:.3g})")
    files = ["ftle.npz"] + _save_fig(fig, tmp, "ftle", s["formats"])
    eng.maps += 2 * n * f.ftle.size
    return files, {"regular_fraction": regular, "threshold": thr,
                   "ftle_mean": float(np.nanmean(f.ftle)), "ftle_max": float(np.nanmax(f.ftle))}


def _subset(n: int, m: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, m)).round().astype(int))


def _run_comparison(scene, step, eng, tmp):
    s = scene.outputs["comparison"]
    pts, _ = _tracer_points(scene)
    pts = pts[_subset(len(pts), s["max_points"])]
    periods = s["periods"]
    if scene.flowing_layer:
        from . import compare

        m = scene.method
        ez, ex, tz, tx = eng.zx
        q = pts if eng.order == "zx" else _swap(pts)
        c = compare.compare(q, ez, ex, tz, tx, periods, backend=m["kind"], solver=m["solver"],
                            rtol=m["rtol"], atol=m["atol"], events=m.get("events", True),
                            dt=m.get("dt"))
        eng.maps += 6 * periods * len(pts)
        summary = c.summary()
        table = compare.format_table(c)
        per_max = summary["period_max"]
    else:  # solid-body rotation: rigid rotation vs integrated bulk field
        p_ex, p_int = pts.copy(), pts.copy()
        per_max, per_med = [], []
        for _ in range(periods):
            p_ex = rigid_period_map(p_ex, scene.theta_z, scene.theta_x, 1, eng.order)
            p_int = eng.advance(p_int, 1)
            err = np.linalg.norm(p_int - p_ex, axis=-1)
            per_max.append(float(err.max()))
            per_med.append(float(np.median(err)))
        eng.maps += 2 * periods * len(pts)
        summary = {"period_max": per_max, "period_median": per_med}
        table = "\n".join([f"rigid rotation vs {eng.describe()}, {len(pts)} points",
                           f"{'period':>8} {'max error':>12} {'median error':>13}"]
                          + [f"{n + 1:>8} {a:>12.3e} {b:>13.3e}"
                             for n, (a, b) in enumerate(zip(per_max, per_med, strict=True))])
    summary = {"points": len(pts), "method": eng.describe(),
               "max_error": float(np.nanmax(per_max)) if np.isfinite(per_max).any()
               else float("nan"), **summary}
    (tmp / "comparison.json").write_text(json.dumps(summary, indent=2) + "\n")
    (tmp / "comparison.txt").write_text(table + "\n")
    files = ["comparison.json", "comparison.txt"]
    if s["plot"]:
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5.0, 3.6), constrained_layout=True)
        n = np.arange(1, periods + 1)
        ax.semilogy(n, np.maximum(per_max, 1e-17), "o-", ms=3, label="max over points")
        ax.semilogy(n, np.maximum(summary["period_median"], 1e-17), "s-", ms=3,
                    label="median")
        from . import plotting

        ax.set_xlabel("period $n$")
        ax.set_ylabel("|integrated - exact|")
        plotting.integer_ticks(ax.xaxis)
        ax.set_title(_title(scene, "comparison", f"1..{periods}") + f"\n{eng.describe()}",
                     fontsize=8)
        ax.legend(fontsize=7, frameon=False, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        files += _save_fig(fig, tmp, "comparison", ("png",))
    return files, {"max_error": summary["max_error"], "points": len(pts)}


_RUNNERS: dict[str, Callable] = {
    "intensity": _run_intensity,
    "pattern": _run_pattern,
    "poincare": _run_poincare,
    "trajectories": _run_trajectories,
    "ftle": _run_ftle,
    "comparison": _run_comparison,
}


def _check_destination(final: Path) -> None:
    if final.exists() and not final.is_dir():
        raise SceneError(f"--out: {final} exists and is not a folder")
    if final.is_dir() and any(final.iterdir()) and not (final / "manifest.json").exists():
        raise SceneError(f"--out: {final} exists and is not the output folder of a scene (no "
                         "manifest.json); remove it or choose another --out")


def _versions() -> dict:
    import sys

    import jax

    from . import __version__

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
    removed = []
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
            shutil.rmtree(d, ignore_errors=True)
            if not d.exists():
                removed.append(d)
                if log:
                    log(f"removed {d} (left by an interrupted run, process {pid} is gone)")
    return removed


def run_scene(scene: Scene, out="out", *, log: Callable[[str], None] | None = None,
              progress: bool = False) -> RunResult:
    """Run a scene's plan; write its outputs and `manifest.json` into `out/<scene name>/`.

    Everything is written into a temporary sibling folder first; the manifest comes last
    (with `"complete": true`), then the folder replaces `out/<name>` (which must be absent,
    empty, or the output of an earlier scene run). On any failure or interrupt (SIGINT or
    SIGTERM under `guard.interrupts`) the temporary folder is removed and `out/<name>` is
    left as it was; temporary folders of killed runs (SIGKILL) are removed by the next run
    (`remove_stale_partials`). `progress`: a tqdm bar over the steps (stderr).

    **Returns:** a `RunResult`. **Raises:** `SceneError` for an unusable `out`;
    `guard.CostError` when the plan's buffers cannot fit in memory; `guard.Interrupted`
    when interrupted; the error of a failing step otherwise.
    """
    steps = plan_scene(scene)
    guard.check_output(out, "dir", "--out")
    final = Path(out) / scene.name
    _check_destination(final)
    estimate_plan(scene, steps).refuse_if_too_big(scene.source)
    final.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_partials(final.parent, scene.name, log)
    tmp = final.parent / f".{scene.name}.partial-{os.getpid()}-{time.time_ns()}"
    tmp.mkdir()
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    t_all = time.perf_counter()
    bar = None
    current = [0, ""]
    try:
        eng = _Engine(scene)
        records, files = [], []
        if progress and len(steps) > 0:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(steps), unit="step", desc=scene.name, leave=False)
        for i, st in enumerate(steps, 1):
            current[:] = [i, st.name]
            if log:
                log(f"{scene.name}: {st.name} ...")
            t0 = time.perf_counter()
            m0 = eng.maps
            fs, summary = _RUNNERS[st.name](scene, st, eng, tmp)
            dt = time.perf_counter() - t0
            records.append({"name": st.name, "seconds": round(dt, 4), "files": fs,
                            "maps": eng.maps - m0, "summary": _jsonable(summary)})
            files += fs
            if log:
                log(f"{scene.name}: {st.name} done in {dt:.2f} s: {', '.join(fs)}")
            if bar is not None:
                bar.update(1)
        manifest = {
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
        if final.exists():
            old = final.parent / f".{scene.name}.old-{os.getpid()}-{time.time_ns()}"
            final.rename(old)
        tmp.rename(final)
        if old is not None:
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


# --------------------------------------------------------------------------------------
# Reference of every key
# --------------------------------------------------------------------------------------


def schema_reference() -> str:
    """Markdown tables of every scene key (type, default, range, meaning), from `SCHEMA`."""
    lines = []
    for table, keys in SCHEMA.items():
        lines += ["", f"### {'top level' if not table else f'[{table}]'}", "",
                  "| key | type | default | allowed | meaning |", "|---|---|---|---|---|"]
        for k, key in keys.items():
            if key.required:
                default = "required"
            elif key.default is None:
                default = "-"
            elif isinstance(key.default, tuple):
                default = f"`{list(key.default)}`"
            else:
                default = f"`{json.dumps(key.default)}`"
            allowed = []
            if key.choices:
                allowed.append(" / ".join(f"`{c}`" for c in key.choices))
            if key.lo is not None or key.hi is not None:
                lo = "" if key.lo is None else f"{key.lo:g} {'<' if key.lo_open else '<='} "
                hi = "" if key.hi is None else f" {'<' if key.hi_open else '<='} {key.hi:g}"
                allowed.append(f"{lo}value{hi}")
            if key.type == "formats":
                allowed.append(" / ".join(f"`{f}`" for f in _FORMATS))
            if key.only:
                allowed.append(f"kind = {', '.join(key.only)}")
            lines.append(f"| `{k}` | {key.type} | {default} | {'; '.join(allowed) or '-'} | "
                         f"{key.doc} |")
    return "\n".join(lines[1:]) + "\n"
