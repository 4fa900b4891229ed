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
from tumbler_ode.integrators import methods as _methods
from tumbler_ode.scenes.schema import (  # noqa: F401
    _TABLES,
    ORBIT_OUTPUTS,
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
    mk = met["kind"]
    given_m = _given("method")
    cls = _methods.METHODS[mk]
    sde, pwi = issubclass(cls, _methods.SDE), issubclass(cls, _methods.PWI)
    # tumbler / effects
    if (sde or pwi) and not eff["flowing_layer"]:
        err("[effects] flowing_layer", f"[method] kind = {mk!r} needs the flowing layer "
            "(flowing_layer = false is solid-body rotation)")
    if pwi:
        for k in ("eps", "eps_z", "eps_x"):
            if k in tum:
                err(f"[tumbler] {k}", "[method] kind = 'pwi' is the zero-thickness limit "
                    "(eps -> 0): it takes no layer depth (remove it)")
        if "layer_depths" in _given("effects"):
            err("[effects] layer_depths", "[method] kind = 'pwi' is the zero-thickness limit "
                "(eps -> 0): it has no layer depths")
    elif eff["flowing_layer"]:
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
    if kind in ("shell", "volume"):
        tr.setdefault("M", 10 if kind == "shell" else 2)
    for k in list(tr):
        key = SCHEMA["tracers"][k]
        if key.only and kind not in key.only:
            if k in _given("tracers"):
                err(f"[tracers] {k}", f"only used with kind = {key.only[0]!r} (kind is "
                    f"{kind!r})")
            del tr[k]
    if kind in ("shell", "volume") and pwi:
        err("[tracers] kind", f"{kind!r} tracers are defined by the layer depth, which "
            "[method] kind = 'pwi' (eps -> 0) does not have: use 'points' or 'grid'")
    if sde and kind == "shell":
        err("[tracers] kind", "diffusing tracers leave their shells: use kind = 'volume' "
            "(the volume measure) or 'points'/'grid' with [method] kind = 'sde'")
    if kind == "volume" and not eff["flowing_layer"]:
        err("[tracers] kind", "'volume' needs the flowing layer (its sampling region and "
            "bins are defined by it); [effects] flowing_layer = false")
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
    # method (dispatch on the registry's class; the SCHEMA lists the names)
    if not sde:
        if "seed" in given_m:
            err("[method] seed", f"only used with kind = 'sde' (kind is {mk!r})")
        met.pop("seed", None)
    if eff["diffusion"] > 0 and not sde:
        err("[effects] diffusion", f"needs [method] kind = 'sde' (the deterministic method "
            f"{mk!r} has no Brownian motion)")
    if "diffusion" not in _given("effects") and "diffusion_where" not in _given("effects"):
        eff.pop("diffusion", None)
        eff.pop("diffusion_where", None)
    elif "diffusion_where" in _given("effects") and not sde:
        err("[effects] diffusion_where", f"only used with [method] kind = 'sde' (kind is "
            f"{mk!r})")
    if issubclass(cls, _methods.Exact | _methods.PWI):
        for k in ("solver", "rtol", "atol", "events", "dt"):
            if k in given_m:
                err(f"[method] {k}", f"only used with kind = 'diffrax', 'scipy' or 'sde' "
                    f"(kind is {mk!r})")
        for k in ("rtol", "atol", "events"):
            met.pop(k, None)
    elif sde:
        if not (eff.get("diffusion", 0.0) > 0 or "peclet" in outs):
            err("[method] kind", "'sde' needs [effects] diffusion > 0 or an [outputs.peclet] "
                "sweep")
        for k in ("rtol", "atol", "events"):
            if k in given_m:
                err(f"[method] {k}", "not an option of kind = 'sde' (a fixed step dt)")
            met.pop(k, None)
        from tumbler_ode.effects import diffusion

        met.setdefault("solver", "heun")
        met.setdefault("dt", 0.01)
        if met["solver"] not in diffusion.SOLVERS:
            err("[method] solver", f"unknown SDE solver {met['solver']!r}"
                f"{_suggest(met['solver'], diffusion.SOLVERS)}")
        if met["dt"] > diffusion.DT_MAX:
            err("[method] dt", f"must be <= {diffusion.DT_MAX:g} for 'sde' (a layer passage "
                f"takes eps*pi), got {met['dt']!r}")
        eff.setdefault("diffusion", 0.0)
        eff.setdefault("diffusion_where", "layer")
    elif issubclass(cls, _methods.Diffrax):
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
    if pwi:
        for o in ("intensity", "pattern", "ftle", "comparison"):
            if o in outs:
                err(f"[outputs.{o}]", "not available with [method] kind = 'pwi': it supports "
                    "trajectories, poincare and exceptional_set")
    if sde:
        for o in ("pattern", "ftle", "comparison"):
            if o in outs:
                err(f"[outputs.{o}]", "not available with [method] kind = 'sde': it supports "
                    "intensity, peclet, trajectories and poincare")
    if "intensity" in outs and kind not in ("shell", "volume"):
        err("[outputs.intensity]", f"needs shell tracers ([tracers] kind = 'shell') or "
            f"volume tracers (kind = 'volume'), got {kind!r}")
    if "peclet" in outs:
        if not sde:
            err("[outputs.peclet]", "needs [method] kind = 'sde' (its solver, dt, seed and "
                "[effects] diffusion_where are those of the sweep)")
        if kind != "volume":
            err("[outputs.peclet]", f"needs volume tracers ([tracers] kind = 'volume'), got "
                f"{kind!r}")
    if "exceptional_set" in outs and not pwi:
        err("[outputs.exceptional_set]", "needs [method] kind = 'pwi' (the cutting lines of "
            "the zero-thickness limit)")
    if kind == "volume":
        for o in ("pattern", "poincare", "ftle"):
            if o in outs:
                err(f"[outputs.{o}]", "not available with [tracers] kind = 'volume': it "
                    "supports intensity, peclet and trajectories")
    for o in ("pattern", "ftle"):
        if o in outs and kind != "shell":
            err(f"[outputs.{o}]", f"needs shell tracers ([tracers] kind = 'shell'), got "
                f"{kind!r}")
    if "poincare" in outs and kind != "shell" and "seeds" in _given("outputs.poincare"):
        err("[outputs.poincare] seeds", "only with shell tracers (with points or grid "
            "tracers, the tracers are the seeds)")
    if "poincare" in outs and kind != "shell":
        outs["poincare"].pop("seeds", None)
    if "comparison" in outs and issubclass(cls, _methods.Exact):
        err("[outputs.comparison]", "compares the exact answer with an integrator: set "
            "[method] kind = 'diffrax' or 'scipy'")
    if "exceptional_set" in outs:
        spec = outs["exceptional_set"]
        ns = spec.get("periods", [float(proto["periods"])])
        for v in ns:
            if v != int(v) or v < 1:
                src = "here" if "periods" in _given("outputs.exceptional_set") else \
                    "[protocol] periods"
                err("[outputs.exceptional_set] periods", f"expected whole numbers >= 1, got "
                    f"{v:g} (from {src})")
        spec["periods"] = sorted({int(v) for v in ns})
    _check_orbit_outputs(d, given, err)
    for o, spec in outs.items():
        if o == "exceptional_set" or o in ORBIT_OUTPUTS:
            continue
        spec.setdefault("periods", proto["periods"])
        lo = SCHEMA[f"outputs.{o}"]["periods"].lo
        if spec["periods"] < lo:
            src = "here" if "periods" in _given(f"outputs.{o}") else "[protocol] periods"
            err(f"[outputs.{o}] periods", f"must be >= {lo:g}, got {spec['periods']} (from "
                f"{src})")


def _check_orbit_outputs(d: dict, given: dict, err) -> None:
    """The rules of `[outputs.orbits]`, `[outputs.branch]`, `[outputs.manifolds]`: shell
    tracers (equal layer depths, the flowing layer), the exact method, and a `stop` of the
    branch in its parameter's range (user units: degrees for the angles)."""
    outs, tr, met = d["outputs"], d["tracers"], d["method"]
    for o in ORBIT_OUTPUTS:
        if o not in outs:
            continue
        if tr["kind"] != "shell":
            err(f"[outputs.{o}]", f"needs shell tracers ([tracers] kind = 'shell': the "
                f"orbits live on the invariant shell Rbar), got {tr['kind']!r}")
        if not issubclass(_methods.METHODS[met["kind"]], _methods.Exact):
            err(f"[outputs.{o}]", f"needs [method] kind = 'exact' (the orbit search, the "
                f"continuation and the manifolds use the exact map's Jacobians), got "
                f"{met['kind']!r}")
    if "branch" not in outs:
        return
    b = outs["branch"]
    eps, rbar = d["tumbler"]["eps_z"], tr["rbar"]
    par, stop = b["parameter"], b["stop"]
    start = {"rbar": rbar, "eps": eps, "theta_z_deg": d["protocol"]["theta_z_deg"],
             "theta_x_deg": d["protocol"]["theta_x_deg"]}[par]
    if par == "rbar" and not eps < stop < 1.0:
        err("[outputs.branch] stop", f"for parameter 'rbar' must lie in (eps, 1) = ({eps:g}, "
            f"1), got {stop!r}")
    if par == "eps" and not 0.0 < stop < rbar:
        err("[outputs.branch] stop", f"for parameter 'eps' must lie in (0, rbar) = (0, "
            f"{rbar:g}), got {stop!r}")
    if par in ("theta_z_deg", "theta_x_deg"):
        from tumbler_ode.core import model

        hi = float(np.degrees(model.THETA_MAX))
        if not 0.0 <= stop <= hi:
            err("[outputs.branch] stop", f"for parameter {par!r} must lie in [0, {hi:g}] "
                f"degrees, got {stop!r}")
    if stop == start:
        err("[outputs.branch] stop", f"equals the start value {start!r} of {par!r}: nothing "
            "to continue")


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
    if tr["kind"] == "volume":
        return tr["K"] * tr["N"] ** 2 * tr["Mr"] * tr["M"] ** 2
    if tr["kind"] == "points":
        return len(tr["points"])
    return len(grid_points(tr["n"], tr["r_max"]))


def _tracer_points(scene: Scene):
    """`(points, gray)` of the scene's tracers (`gray` is `None` except for a shell or the
    volume: `volume.seed_volume_tracers`, gray where `x >= 0`)."""
    tr = scene.tracers
    if tr["kind"] == "shell":
        pts, gray = shells.seed_tracers(tr["rbar"], scene.eps_z, tr["N"], tr["M"])
        return np.asarray(pts), np.asarray(gray)
    if tr["kind"] == "volume":
        from tumbler_ode.analysis import volume

        pts, gray, _ = volume.seed_volume_tracers(scene.eps_z, scene.eps_x, tr["K"], tr["N"],
                                                  tr["M"], tr["Mr"])
        return np.asarray(pts), np.asarray(gray)
    if tr["kind"] == "points":
        return np.asarray(tr["points"], dtype=np.float64), None
    return grid_points(tr["n"], tr["r_max"]), None
