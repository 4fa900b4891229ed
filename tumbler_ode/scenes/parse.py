"""Reading a scene: `load_scene`, `apply_overrides`, `parse_scene` (types and ranges from the
SCHEMA, then the consistency rules of the method and the tracers here, then each output's
own rules: `Output.check`).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tumbler_ode import guard
from tumbler_ode import methods as _methods
from tumbler_ode.analysis import band
from tumbler_ode.effects import splitting
from tumbler_ode.integrators import diffrax_ivp
from tumbler_ode.scenes.outputs import OUTPUTS
from tumbler_ode.scenes.rules import Given as _Given
from tumbler_ode.scenes.rules import defaults as _defaults
from tumbler_ode.scenes.rules import with_table as _with
from tumbler_ode.scenes.rules import without as _without
from tumbler_ode.scenes.scene import Scene, grid_points
from tumbler_ode.scenes.schema import OUTPUT_KINDS, SCHEMA, TABLES, SceneError, check_table
from tumbler_ode.scenes.schema import suggest as _suggest

#: Longest scene name (its output folder and the `.NAME.partial-PID-NS` folder beside it
#: stay within the 255 bytes a file name may have).
NAME_MAX = 100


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
        # not a FIFO or a device (which would block or never end), and at most
        # guard.INPUT_FILE_MAX bytes, checked before reading
        guard.check_input_file(path, "scene file")
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise SceneError(f"{path}: cannot read the scene file ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise SceneError(f"{path}: not a UTF-8 text file (byte {e.start}: "
                         f"{e.object[e.start:e.start + 1]!r}); scene files are TOML in "
                         "UTF-8") from None
    except ValueError as e:
        raise SceneError(f"cannot read the scene file {e}") from None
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
        if isinstance(raw[k], dict) and k not in TABLES:
            raise SceneError(f"{source}: [{k}]: unknown table{_suggest(k, TABLES)}")
    for k in top:
        if k in TABLES:
            raise SceneError(f"{source}: {k}: expected a table [{k}], got {top[k]!r}")
    if "protocol" not in raw:
        raise SceneError(f"{source}: [protocol]: missing table (theta_z_deg, theta_x_deg, "
                         "periods)")
    data: dict[str, Any] = {"": check_table(top, "", source)}
    for t in ("tumbler", "protocol", "effects", "method", "segregation"):
        data[t] = check_table(raw.get(t, {}), t, source)
    if "tracers" not in raw:
        raise SceneError(f"{source}: [tracers]: missing table (kind = 'shell', 'points' "
                         "or 'grid')")
    data["tracers"] = check_table(raw["tracers"], "tracers", source)
    outs = raw.get("outputs", {})
    data["outputs"] = _check_outputs(outs, source)
    given = {t: set(raw.get(t, {})) for t in ("tumbler", "protocol", "effects", "method",
                                                 "tracers", "segregation")}
    given.update({f"outputs.{k}": set(v) for k, v in outs.items() if isinstance(v, dict)})
    data = _check_consistency(data, given, source)
    name = data[""].get("name", default_name)
    if not name or any(c in name for c in '/\\:*?"<>|') or name.startswith("."):
        raise SceneError(f"{source}: name: {name!r} is not usable as a folder name")
    if len(name) > NAME_MAX or not name.isprintable():
        raise SceneError(f"{source}: name: {name[:40]!r}{'...' if len(name) > 40 else ''} "
                         f"is not usable as a folder name (at most {NAME_MAX} printable "
                         "characters, no newline or control character)")
    data = _with(data, "", {**data[""], "name": name})
    return Scene(name=name, source=source, data=data)


def _check_outputs(outs, source: str) -> dict:
    """The `[outputs.KIND]` tables checked against the SCHEMA (`KIND = true`: the defaults;
    `false`: not asked for); at least one output."""
    if not isinstance(outs, dict):
        raise SceneError(f"{source}: [outputs]: expected a table, got {outs!r}")
    checked = {}
    for k, v in outs.items():
        if k not in OUTPUT_KINDS:
            raise SceneError(f"{source}: [outputs.{k}]: unknown output"
                             f"{_suggest(k, OUTPUT_KINDS)}")
        if v is True:
            v = {}
        elif v is False:
            continue
        checked[k] = check_table(v, f"outputs.{k}", source)
    if not checked:
        raise SceneError(f"{source}: [outputs]: no output requested: add one of "
                         f"{', '.join(f'[outputs.{k}]' for k in OUTPUT_KINDS)}")
    return checked


# --------------------------------------------------------------------------------------
# Consistency rules of the method and the tracers: small functions, each taking the
# scene's tables and returning them normalised (`rules`), applied in order by
# `_check_consistency`; the outputs' rules are their `check`
# --------------------------------------------------------------------------------------


def _method(d: dict) -> type[_methods.Method]:
    """The registry's class of the scene's method: the rules ask it what the method is
    (`is_stochastic`, `closed_form`, `uses_layer_depth`, `is_exact_map`) and which options
    it has (`_has_option`)."""
    return _methods.METHODS[d["method"]["kind"]]


def _has_option(d: dict, option: str) -> bool:
    """Whether the scene's method has the option (a field of its class) `option`."""
    return option in {f.name for f in dataclasses.fields(_method(d))}


def _family(d: dict) -> str:
    """The family of the scene's method, from its class constants, for the outputs' checks:
    `"exact"` (closed form: the exact map or the PWI), `"sde"` (stochastic: the SDE or the
    split-step scheme), or `"integrator"`."""
    cls = _method(d)
    return "exact" if cls.closed_form else "sde" if cls.is_stochastic else "integrator"


def _is_pwi(d: dict) -> bool:
    """The zero-thickness limit: a method that reads no layer depth."""
    return not _method(d).uses_layer_depth


def _rule_stochastic_needs_layer(d: dict, g: _Given) -> dict:
    """The diffusion methods and the PWI need the flowing layer."""
    mk = d["method"]["kind"]
    if (_method(d).is_stochastic or _is_pwi(d)) and not d["effects"]["flowing_layer"]:
        g.err("[effects] flowing_layer", f"[method] kind = {mk!r} needs the flowing layer "
              "(flowing_layer = false is solid-body rotation)")
    return d


def _rule_pwi_has_no_depth(d: dict, g: _Given) -> dict:
    """The PWI (eps -> 0) takes no layer depth."""
    if not _is_pwi(d):
        return d
    for k in ("eps", "eps_z", "eps_x"):
        if k in d["tumbler"]:
            g.err(f"[tumbler] {k}", "[method] kind = 'pwi' is the zero-thickness limit "
                  "(eps -> 0): it takes no layer depth (remove it)")
    if "layer_depths" in g("effects"):
        g.err("[effects] layer_depths", "[method] kind = 'pwi' is the zero-thickness limit "
              "(eps -> 0): it has no layer depths")
    return d


def _rule_symmetric_depths(d: dict, g: _Given) -> dict:
    """With the flowing layer and symmetric depths: `eps`, or `eps_z == eps_x`;
    normalised to `eps_z` and `eps_x`."""
    tum = d["tumbler"]
    if _is_pwi(d) or not d["effects"]["flowing_layer"]:
        return d
    if "eps" in tum and ("eps_z" in tum or "eps_x" in tum):
        g.err("[tumbler] eps", "give either eps (both rotations) or eps_z and eps_x, not both")
    if d["effects"]["layer_depths"] != "symmetric":
        return d
    if "eps" in tum:
        return _with(d, "tumbler", {**_without(tum, "eps"), "eps_z": tum["eps"],
                                    "eps_x": tum["eps"]})
    if "eps_z" in tum and "eps_x" in tum:
        if tum["eps_z"] != tum["eps_x"]:
            g.err("[tumbler] eps_x", f"[effects] layer_depths = 'symmetric' needs eps_z == "
                  f"eps_x, got {tum['eps_z']!r} and {tum['eps_x']!r} (set layer_depths = "
                  "'independent')")
    elif "eps_z" in tum or "eps_x" in tum:
        one = "eps_x" if "eps_z" in tum else "eps_z"
        g.err(f"[tumbler] {one}", "missing: give eps (both rotations) or both eps_z and "
              "eps_x")
    else:
        g.err("[tumbler] eps", "missing: the layer depth (eps, or eps_z and eps_x)")
    return d


def _rule_independent_depths(d: dict, g: _Given) -> dict:
    """With the flowing layer and independent depths: `eps_z` and `eps_x`, not `eps`."""
    tum = d["tumbler"]
    if _is_pwi(d) or not d["effects"]["flowing_layer"] or \
            d["effects"]["layer_depths"] == "symmetric":
        return d
    if "eps" in tum:
        g.err("[tumbler] eps", "[effects] layer_depths = 'independent' needs eps_z and eps_x, "
              "not eps")
    for k in ("eps_z", "eps_x"):
        if k not in tum:
            g.err(f"[tumbler] {k}", "missing: [effects] layer_depths = 'independent' needs "
                  "both eps_z and eps_x")
    return d


def _rule_no_layer_no_depths(d: dict, g: _Given) -> dict:
    """Without the flowing layer the depths play no part (documented): `[tumbler]` is
    emptied, `layer_depths` refused."""
    if _is_pwi(d) or d["effects"]["flowing_layer"]:
        return d
    if "layer_depths" in g("effects"):
        g.err("[effects] layer_depths", "has no meaning without the flowing layer "
              "(flowing_layer = false)")
    return _with(d, "tumbler", {})


def _rule_tracer_keys(d: dict, g: _Given) -> dict:
    """The default `M` of shell and volume tracers; the keys of other tracer kinds are
    refused when given, dropped when defaulted."""
    tr = d["tracers"]
    kind = tr["kind"]
    if kind in ("shell", "volume"):
        tr = _defaults(tr, M=10 if kind == "shell" else 2)
    for k in tr:
        only = SCHEMA["tracers"][k].only
        if only and kind not in only and k in g("tracers"):
            g.err(f"[tracers] {k}", f"only used with kind = {only[0]!r} (kind is {kind!r})")
    return _with(d, "tracers", {k: v for k, v in tr.items()
                                if not SCHEMA["tracers"][k].only
                                or kind in SCHEMA["tracers"][k].only})


def _rule_tracers_and_method(d: dict, g: _Given) -> dict:
    """Shell and volume tracers are defined by the layer depth (not the PWI's); diffusing
    shell tracers leave their shell, so they are measured in the band `Rbar +- band_width`
    (default `band.WIDTH`); the volume needs the flowing layer."""
    kind = d["tracers"]["kind"]
    if kind in ("shell", "volume") and _is_pwi(d):
        g.err("[tracers] kind", f"{kind!r} tracers are defined by the layer depth, which "
              "[method] kind = 'pwi' (eps -> 0) does not have: use 'points' or 'grid'")
    if _method(d).is_stochastic and kind == "shell":
        # diffusing tracers leave their shell: I(n) is measured in the band Rbar +- w
        d = _with(d, "tracers", _defaults(d["tracers"], band_width=band.WIDTH))
    if kind == "volume" and not d["effects"]["flowing_layer"]:
        g.err("[tracers] kind", "'volume' needs the flowing layer (its sampling region and "
              "bins are defined by it); [effects] flowing_layer = false")
    return d


def _rule_shell_tracers(d: dict, g: _Given) -> dict:
    """A shell needs the flowing layer, symmetric depths and `eps < rbar < 1`."""
    tr = d["tracers"]
    if tr["kind"] != "shell":
        return d
    if not d["effects"]["flowing_layer"]:
        g.err("[tracers] kind", "'shell' needs the flowing layer (the shell's bulk zone and "
              "bins are defined by it); [effects] flowing_layer = false")
    if d["effects"]["layer_depths"] != "symmetric":
        g.err("[tracers] kind", "invariant shells exist only for symmetric layer depths "
              "([effects] layer_depths = 'independent')")
    if "rbar" not in tr:
        g.err("[tracers] rbar", "missing (required with kind = 'shell')")
    e = d["tumbler"]["eps_z"]
    if not (e < tr["rbar"] < 1.0):
        g.err("[tracers] rbar", f"must lie in (eps, 1) = ({e:g}, 1), got {tr['rbar']!r}")
    return d


def _rule_points_and_grid(d: dict, g: _Given) -> dict:
    """Explicit points are required; a grid must hold a point."""
    tr = d["tracers"]
    if tr["kind"] == "points" and "points" not in tr:
        g.err("[tracers] points", "missing (required with kind = 'points')")
    elif tr["kind"] == "grid" and len(grid_points(tr["n"], tr["r_max"])) == 0:
        g.err("[tracers] n", f"the lattice of spacing 2/{tr['n']} has no point with |p| <= "
              f"{tr['r_max']:g}")
    return d


def _rule_seed(d: dict, g: _Given) -> dict:
    """`seed` belongs to the diffusion methods (dropped otherwise)."""
    if _method(d).is_stochastic:
        return d
    if "seed" in g("method"):
        g.err("[method] seed", f"only used with kind = 'sde' or 'split' (kind is "
              f"{d['method']['kind']!r})")
    return _with(d, "method", _without(d["method"], "seed"))


def _rule_diffusion(d: dict, g: _Given) -> dict:
    """Diffusion needs a diffusion method; the diffusion keys are dropped when the file
    gives none."""
    mk, sde, eff = d["method"]["kind"], _method(d).is_stochastic, d["effects"]
    if eff["diffusion"] > 0 and not sde:
        g.err("[effects] diffusion", f"needs [method] kind = 'sde' or 'split' (the "
              f"deterministic method {mk!r} has no Brownian motion)")
    keys = ("diffusion", "diffusion_where", "diffusion_bulk")
    if not any(k in g("effects") for k in keys):
        return _with(d, "effects", _without(eff, *keys))
    for k in keys[1:]:
        if k in g("effects") and not sde:
            g.err(f"[effects] {k}", f"only used with [method] kind = 'sde' or 'split' "
                  f"(kind is {mk!r})")
    if "diffusion_bulk" in g("effects") and sde:
        try:
            splitting.check_bulk(eff["diffusion_bulk"], eff.get("diffusion", 0.0),
                                 eff.get("diffusion_where", "layer"))
        except ValueError as e:
            g.err("[effects] diffusion_bulk", str(e).replace("D_bulk", "diffusion_bulk", 1))
    return d


def _rule_exact_options(d: dict, g: _Given) -> dict:
    """The exact map and the PWI take no solver options (the defaulted ones are
    dropped)."""
    if not _method(d).closed_form:
        return d
    for k in ("solver", "rtol", "atol", "events", "dt"):
        if k in g("method"):
            g.err(f"[method] {k}", f"only used with kind = 'diffrax', 'scipy', 'sde' or "
                  f"'split' (kind is {d['method']['kind']!r})")
    return _with(d, "method", _without(d["method"], "rtol", "atol", "events"))


def _rule_sde_options(d: dict, g: _Given) -> dict:
    """The diffusion methods: diffusion or a Péclet sweep, a fixed step (no tolerances).
    The SDE: a known solver and `dt <= DT_MAX`, defaults `heun`, `dt = 0.01`. The split-step
    scheme: no solver, `dt` (default `splitting.DT_DEFAULT`) at most `DT_MAX` and shorter
    than each layer passage `eps*pi`. No diffusion and in the layer by default."""
    if not _method(d).is_stochastic:
        return d
    from tumbler_ode.effects import diffusion  # only for the SDE (its machinery is lazy)

    mk = d["method"]["kind"]
    if not (d["effects"].get("diffusion", 0.0) > 0 or "peclet" in d["outputs"]):
        g.err("[method] kind", f"{mk!r} needs [effects] diffusion > 0 or an [outputs.peclet] "
              "sweep")
    for k in ("rtol", "atol", "events"):
        if k in g("method"):
            g.err(f"[method] {k}", f"not an option of kind = {mk!r} (a fixed step dt)")
    if not _has_option(d, "solver"):
        return _split_options(d, g)
    met = _defaults(_without(d["method"], "rtol", "atol", "events"), solver="heun", dt=0.01)
    if met["solver"] not in diffusion.SOLVERS:
        g.err("[method] solver", f"unknown SDE solver {met['solver']!r}"
              f"{_suggest(met['solver'], diffusion.SOLVERS)}")
    if met["dt"] > diffusion.DT_MAX:
        g.err("[method] dt", f"must be <= {diffusion.DT_MAX:g} for 'sde' (a layer passage "
              f"takes eps*pi), got {met['dt']!r}")
    d = _with(d, "method", met)
    return _with(d, "effects", _defaults(d["effects"], diffusion=0.0, diffusion_where="layer",
                                                diffusion_bulk=0.0))


def _split_options(d: dict, g: _Given) -> dict:
    """The split-step scheme's `[method]` (`dt` defaulted and checked; no solver)."""
    if "solver" in g("method"):
        g.err("[method] solver", "not an option of kind = 'split' (the exact map and "
              "Gaussian steps; there is no solver to choose)")
    met = _defaults(_without(d["method"], "rtol", "atol", "events", "solver"),
                    dt=splitting.DT_DEFAULT)
    eps = [d["tumbler"][k] for k in ("eps_z", "eps_x") if k in d["tumbler"]]
    try:
        splitting.check_options(0.0, "layer", met["dt"])
        if eps and met["dt"] >= np.pi * min(eps):
            raise ValueError(f"must be shorter than the layer passage eps*pi = "
                             f"{np.pi * min(eps):.4g}, got {met['dt']!r}")
    except ValueError as e:
        g.err("[method] dt", str(e).removeprefix("dt ").removeprefix("(step, radians of "
                                                                     "rotation) "))
    d = _with(d, "method", met)
    return _with(d, "effects", _defaults(d["effects"], diffusion=0.0, diffusion_where="layer",
                                                diffusion_bulk=0.0))


def _known_solver(d: dict, g: _Given, default: str, known, what: str) -> dict:
    """`[method]` with `solver` defaulted; an error (with a suggestion) for an unknown one."""
    met = _defaults(d["method"], solver=default)
    if met["solver"] not in known:
        g.err("[method] solver", f"unknown {what} {met['solver']!r}"
              f"{_suggest(met['solver'], known)}")
    return met


def _rule_diffrax_options(d: dict, g: _Given) -> dict:
    """diffrax (the method with the option `events`): a known solver (default `tsit5`); a
    fixed-step solver needs `dt`."""
    if not _has_option(d, "events"):
        return d
    met = _known_solver(d, g, "tsit5", diffrax_ivp.SOLVERS, "diffrax solver")
    if met["solver"] in diffrax_ivp.FIXED_STEP_SOLVERS and "dt" not in met:
        g.err("[method] dt", f"missing: solver {met['solver']!r} has no error estimate and "
              "needs a fixed step dt")
    return _with(d, "method", met)


def _rule_scipy_options(d: dict, g: _Given) -> dict:
    """scipy (the method with the option `method`, a `solve_ivp` method): a known method
    (default `DOP853`); the crossings are always located and there is no fixed step."""
    if not _has_option(d, "method"):
        return d
    # lazy: scipy.integrate is heavy to import; only the scipy method needs it
    from tumbler_ode.integrators import scipy_ivp  # scipy.integrate: seconds to import

    met = _known_solver(d, g, "DOP853", scipy_ivp.METHODS, "scipy method")
    if "events" in g("method") and not met["events"]:
        g.err("[method] events", "the scipy reference always locates the crossings "
              "(events = false is diffrax only)")
    if "dt" in g("method"):
        g.err("[method] dt", "the scipy reference has no fixed-step mode (dt is diffrax "
              "only)")
    return _with(d, "method", met)


def _rule_method_builds(d: dict, g: _Given) -> dict:
    """The `[method]` table builds its method through the registry
    (`methods.method_from_table`, with `[effects]`): a `ValueError` of the method's own
    checks is the scene's error."""
    try:
        _methods.method_from_table(d["method"], d["effects"]["flowing_layer"], d["effects"])
    except ValueError as e:
        g.err("[method]", str(e))
    return d


def _rule_segregation_table(d: dict, g: _Given) -> dict:
    """`[segregation]` (the effect) is read by `[outputs.segregation]` only: refused in a
    scene without that output when given, dropped when defaulted."""
    if "segregation" in d["outputs"]:
        return d
    if g("segregation"):
        g.err("[segregation]", "only used by [outputs.segregation] (add it, or remove "
              "the table)")
    return {k: v for k, v in d.items() if k != "segregation"}


#: The consistency rules of the method and the tracers, in the order they are checked (the
#: first contradiction found is the one reported); then each output's `check`.
_RULES = (
    _rule_stochastic_needs_layer, _rule_pwi_has_no_depth, _rule_symmetric_depths,
    _rule_independent_depths, _rule_no_layer_no_depths, _rule_tracer_keys,
    _rule_tracers_and_method, _rule_shell_tracers, _rule_points_and_grid, _rule_seed,
    _rule_diffusion, _rule_exact_options, _rule_sde_options, _rule_diffrax_options,
    _rule_scipy_options, _rule_method_builds, _rule_segregation_table,
)


def _check_consistency(d: dict, given: dict, source: str) -> dict:
    """The contradictions between tables (`given`: the keys the file gave, per table):
    `_RULES` applied in order, then the `check` of each output the scene asks for (in the
    order of `OUTPUT_KINDS`). **Returns:** the tables normalised (a new dict; `d` is not
    mutated). **Raises:** `SceneError` naming the file, the table and the key."""
    g = _Given(source, given)
    for rule in _RULES:
        d = rule(d, g)
    g = dataclasses.replace(g, family=_family(d), pwi=_is_pwi(d))
    for k in OUTPUT_KINDS:
        if k in d["outputs"]:
            d = OUTPUTS[k]().check(d, g)
    return d
