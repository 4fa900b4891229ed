"""Reading a scene: `load_scene`, `apply_overrides`, `parse_scene` (types and ranges from the
SCHEMA, then the consistency rules), the `Scene` value and its tracers.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tumbler_ode.core import shells
from tumbler_ode.scenes.schema import (  # noqa: F401
    _TABLES,
    OUTPUT_KINDS,
    SCHEMA,
    SceneError,
    _check_table,
    _suggest,
)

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


def parse_scene(raw: dict, source: str = "scene", default_name: str = "scene") -> Scene:  # noqa: C901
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


def _check_consistency(d: dict, given: dict, source: str) -> None:  # noqa: C901, PLR0915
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
        from tumbler_ode.integrators import diffrax_ivp as integrate

        met.setdefault("solver", "tsit5")
        if met["solver"] not in integrate.SOLVERS:
            err("[method] solver", f"unknown diffrax solver {met['solver']!r}"
                f"{_suggest(met['solver'], integrate.SOLVERS)}")
        if met["solver"] in integrate.FIXED_STEP_SOLVERS and "dt" not in met:
            err("[method] dt", f"missing: solver {met['solver']!r} has no error estimate and "
                "needs a fixed step dt")
    else:
        from tumbler_ode.integrators import scipy_ivp as reference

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
