"""The one scene SCHEMA (every table and key, with its type, range, default and help), the
validation of a value against it, and `schema_reference` (generates `docs/SCENES.md`).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from tumbler_ode.core import model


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
      of image formats), `"numbers"` (a non-empty list of finite numbers, each in range);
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
_SEEDS = "seed points of the orbit search per period (one search is shared by the orbit " \
    "outputs with the same seeds)"
#: `[outputs.branch] parameter` choices (user units) -> `continuation.PARAMETERS`.
BRANCH_PARAMETERS = {"rbar": "rbar", "eps": "eps", "theta_z_deg": "theta_z",
                     "theta_x_deg": "theta_x"}
_BRANCH_PARAMETERS = tuple(BRANCH_PARAMETERS)
#: The outputs of the dynamics on a shell (no `periods` key: they are not runs of periods).
ORBIT_OUTPUTS = ("orbits", "branch", "manifolds")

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
        "diffusion": Key("number", "collisional diffusion coefficient D (units of omega R^2; "
                         "Pe = 1/D); 0: none. Needs [method] kind = 'split' or 'sde'", default=0.0,
                         lo=0.0),
        "diffusion_where": Key("choice", "where the tracers diffuse (split, sde)",
                               default="layer", choices=("layer", "everywhere")),
        "diffusion_bulk": Key("number", "collisional diffusion coefficient D_B in the bulk "
                              "(omega R^2) with diffusion_where = 'layer'; 0: none (the "
                              "interface reflects); 0 < D_B != D: the skew interface rule "
                              "(split, sde; a Peclet sweep keeps D_B / D)", default=0.0,
                              lo=0.0),
    },
    "tracers": {
        "kind": Key("choice", "tracer set", required=True,
                    choices=("shell", "points", "grid", "volume")),
        "rbar": Key("number", "shell label Rbar in (eps, 1)", only=("shell",)),
        "N": Key("int", "bins per direction (N x N equal-area bins)", default=14, lo=1,
                 only=("shell", "volume")),
        "M": Key("int", "tracers per bin and direction (shell: N^2 M^2 tracers; default 10; "
                 "volume: default 2)", lo=1, only=("shell", "volume")),
        "K": Key("int", "radial bins of equal bulk volume (the volume measure)", default=6,
                 lo=1, only=("volume",)),
        "Mr": Key("int", "radial sub-shells per radial bin (K N^2 Mr M^2 tracers)", default=2,
                  lo=1, only=("volume",)),
        "band_width": Key("number", "half-width w of the band of shell labels Rbar +- w in "
                          "which I(n) is measured (tumbler radii; default 0.05 with [method] "
                          "kind = 'split' or 'sde', whose tracers leave their shell; without "
                          "diffusion the band measure equals the shell measure)", lo=0.0, hi=1.0,
                          lo_open=True, hi_open=True, only=("shell",)),
        "points": Key("points", "explicit points [[x, y, z], ...] in the half ball",
                      only=("points",)),
        "n": Key("int", "lattice points per unit length / 2: spacing 2/n (cell centres)",
                 default=8, lo=1, hi=200, only=("grid",)),
        "r_max": Key("number", "keep lattice points with |p| <= r_max", default=1.0,
                     lo=0.0, hi=1.0, lo_open=True, only=("grid",)),
    },
    "method": {
        "kind": Key("choice", "how trajectories are computed", default="exact",
                    choices=("exact", "diffrax", "scipy", "sde", "split", "pwi")),
        "solver": Key("str", "diffrax solver (default 'tsit5'), scipy method (default "
                      "'DOP853'); sde: euler | heun (default) | sea | shark | sra1"),
        "rtol": Key("number", "relative tolerance", default=1e-10, lo=1e-15, hi=1.0),
        "atol": Key("number", "absolute tolerance", default=1e-12, lo=0.0, hi=1.0,
                    lo_open=True),
        "events": Key("bool", "locate the layer/bulk crossings (diffrax; scipy always does)",
                      default=True),
        "dt": Key("number", "fixed step size (diffrax; needed by fixed-step solvers); sde: "
                  "the fixed step (default 0.01); split: the step (default 0.05, shorter "
                  "than the layer passage eps*pi)", lo=0.0, lo_open=True),
        "seed": Key("int", "seed of the random paths (sde, split): tracer i uses "
                    "fold_in(seed, i)",
                    default=0, lo=0),
    },
    "segregation": {
        "S": Key("number", "segregation length S (tumbler radii): large grains drift up with "
                 "S gdot (1 - c_l), gdot = 1/eps^2; Pe_s = S/(eps D)", default=0.0, lo=0.0),
        "D": Key("number", "collisional diffusion in the flowing layer (omega R^2; the split "
                 "scheme)", default=0.01, lo=0.0),
        "fractions": Key("numbers", "volume fractions [large, small], each in (0, 1), "
                         "summing to 1", default=(0.5, 0.5), lo=0.0, hi=1.0, lo_open=True,
                         hi_open=True),
        "cells": Key("numbers", "[n_h, n_d]: the concentration's cells in the layer "
                     "(n_h x n_h horizontal squares, n_d depth intervals)", default=(6, 4),
                     lo=1.0),
        "dilute": Key("choice", "dilute limit: every tracer a large grain among small ones "
                      "(w = S gdot) or a small one among large ones", default="none",
                      choices=("none", "large", "small")),
        "dt": Key("number", "step (radians of rotation), shorter than eps*pi", default=0.05,
                  lo=0.0, lo_open=True),
        "seed": Key("int", "seed of the species and of the split scheme's random numbers",
                    default=0, lo=0),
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
    "outputs.peclet": {
        "periods": Key("int", _OUT_PERIODS, lo=1),
        "pe": Key("numbers", "Péclet numbers Pe = 1/D of the sweep", required=True, lo=0.0,
                  lo_open=True),
        "deterministic": Key("bool", "also the curve at Pe = inf (the exact map on the same "
                             "tracers)", default=True),
        "plot": Key("bool", "write peclet.png (bias and tau against Pe)", default=True),
    },
    "outputs.segregation": {
        "periods": Key("int", _OUT_PERIODS, lo=1),
        "every": Key("int", "measure every k-th period (and the last)", default=1, lo=1),
        "depth_bins": Key("int", "relative-depth bins of c_l in the layer", default=6, lo=1),
        "shell_bins": Key("int", "bins of c_l against the shell label (equal in Rbar^3)",
                          default=8, lo=1),
        "plot": Key("bool", "write segregation.png (index, c_l against depth and shell "
                    "label over time) and segregation_patterns.png (species on two shells "
                    "and in a slice, last period)", default=True),
    },
    "outputs.exceptional_set": {
        "rbar": Key("number", "shell radius of the figure and of Phi", default=1.0, lo=0.0,
                    hi=1.0, lo_open=True),
        "periods": Key("numbers", "iteration counts N of the coverage Phi (whole numbers "
                       ">= 1; default: [protocol] periods)", lo=1.0),
        "thickness": Key("numbers", "line thicknesses d of Phi", default=(0.005, 0.01, 0.02),
                         lo=0.0, lo_open=True),
        "samples": Key("int", "Monte Carlo points on the hemisphere", default=20000, lo=100),
        "figure_periods": Key("int", "N of the Lambert-disk figure (default: min(40, max "
                              "N))", lo=1),
        "formats": Key("formats", "image formats", default=("png",)),
    },
    "outputs.orbits": {
        "max_period": Key("int", "largest period k searched (periods 1..k) on the shell "
                          "(periodic_orbits.periodic_orbits)", default=2, lo=1, hi=12),
        "seeds": Key("int", _SEEDS, default=16, lo=1),
        "iterations": Key("int", "Davidchack-Lai iterations per seed", default=30, lo=0),
        "tol": Key("number", "keep orbits with |P^k(q) - q| <= tol at every point",
                   default=1e-12, lo=0.0, hi=1e-6, lo_open=True),
        "background": Key("choice", "background of orbits.png: a light Poincaré section "
                          "(16 seeds, 300 periods) or none", default="poincare",
                          choices=("poincare", "none")),
        "plot": Key("bool", "write orbits.png (the orbits on the Lambert disk)", default=True),
    },
    "outputs.branch": {
        "period": Key("int", "period k of the continued orbit", default=1, lo=1, hi=12),
        "kind": Key("choice", "which orbits of the search qualify (hyperbolic: trace > 2 or "
                    "< -2)", default="elliptic", choices=("elliptic", "hyperbolic", "any")),
        "index": Key("int", "which of the qualifying orbits (0: smallest longitude)",
                     default=0, lo=0),
        "parameter": Key("choice", "the parameter continued (angles in degrees)",
                         default="rbar", choices=_BRANCH_PARAMETERS),
        "stop": Key("number", "the value of `parameter` to reach (degrees for the angles)",
                    required=True),
        "step": Key("number", "largest pseudo-arclength step, in the units of (point, "
                    "parameter): radians for the angles", default=0.01, lo=0.0, hi=0.5,
                    lo_open=True),
        "max_steps": Key("int", "most continuation steps", default=2000, lo=1),
        "seeds": Key("int", _SEEDS, default=16, lo=1),
        "plot": Key("bool", "write branch.png (trace against the parameter)", default=True),
    },
    "outputs.manifolds": {
        "period": Key("int", "period k of the hyperbolic point", default=1, lo=1, hi=12),
        "index": Key("int", "which hyperbolic orbit of the search (0: smallest longitude); "
                     "its first point", default=0, lo=0),
        "arclength": Key("number", "length each of the four branches is grown to",
                         default=2.0, lo=0.0, hi=50.0, lo_open=True),
        "max_spacing": Key("number", "largest distance between consecutive manifold points",
                           default=0.01, lo=0.0, hi=0.5, lo_open=True),
        "max_homoclinic": Key("int", "most homoclinic points per pair of branches (0: none)",
                              default=3, lo=0),
        "seeds": Key("int", _SEEDS, default=16, lo=1),
        "plot": Key("bool", "write manifolds.png (the branches on the Lambert disk)",
                    default=True),
    },
}

#: The outputs a scene can ask for.
OUTPUT_KINDS = tuple(k.split(".", 1)[1] for k in SCHEMA if k.startswith("outputs."))
TABLES = tuple(k for k in SCHEMA if k and not k.startswith("outputs.")) + ("outputs",)
FORMATS = ("png", "pdf", "svg")


def _label(table: str) -> str:
    return f"[{table}] " if table else ""


def suggest(name: str, known: Iterable[str]) -> str:
    """`"; did you mean 'x'?"` for a close match (ignoring case), else the list."""
    known = list(known)
    low = {k.lower(): k for k in known}
    m = difflib.get_close_matches(str(name).lower(), list(low), n=1, cutoff=0.6)
    return f"; did you mean {low[m[0]]!r}?" if m else f"; expected one of {sorted(known)}"


def _range_problem(x, key: Key, every: bool = False) -> str | None:
    """The message for a number outside `key`'s bounds, or None."""
    pre = "every value must be" if every else "must be"
    if key.lo is not None and (x < key.lo or (key.lo_open and x == key.lo)):
        return f"{pre} {'>' if key.lo_open else '>='} {key.lo:g}, got {x!r}"
    if key.hi is not None and (x > key.hi or (key.hi_open and x == key.hi)):
        return f"{pre} {'<' if key.hi_open else '<='} {key.hi:g}, got {x!r}"
    return None


def _is_number(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _value_bool(v, key: Key):
    if not isinstance(v, bool):
        raise ValueError(f"expected true or false, got {v!r}")
    return v


def _value_str(v, key: Key):
    if not isinstance(v, str):
        raise ValueError(f"expected a string, got {v!r}")
    if key.type == "choice" and v not in key.choices:
        m = difflib.get_close_matches(v, list(key.choices), n=1, cutoff=0.6)
        hint = f"; did you mean {m[0]!r}?" if m else ""
        raise ValueError(f"expected one of {list(key.choices)}, got {v!r}{hint}")
    return v


def _value_formats(v, key: Key):
    vals = [v] if isinstance(v, str) else v
    if not isinstance(vals, list) or not vals or not all(isinstance(f, str) for f in vals):
        raise ValueError(f"expected a format or a list of formats from {list(FORMATS)}, "
                         f"got {v!r}")
    for f in vals:
        if f not in FORMATS:
            raise ValueError(f"unknown image format {f!r}: expected one of {list(FORMATS)}")
    return tuple(dict.fromkeys(vals))  # each format once (the manifest lists what exists)


def _value_numbers(v, key: Key):
    if not isinstance(v, list) or not v or not all(
            _is_number(x) and math.isfinite(x) for x in v):
        raise ValueError(f"expected a non-empty list of finite numbers, got {v!r}")
    for x in v:
        msg = _range_problem(x, key, every=True)
        if msg:
            raise ValueError(msg)
    return [float(x) for x in v]


def _value_points(v, key: Key):
    try:
        p = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"expected a list of [x, y, z] points, got {v!r}") from None
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"expected a non-empty list of [x, y, z] points, got shape {p.shape}")
    model.check_points(p, name="points")
    return p.tolist()


def _value_number(v, key: Key):
    whole = key.type == "int"
    if not _is_number(v):
        raise ValueError(f"expected {'a whole number' if whole else 'a number'}, got {v!r}")
    if not math.isfinite(v):
        raise ValueError(f"expected a finite number, got {v!r}")
    if whole and float(v) != int(v):
        raise ValueError(f"expected a whole number, got {v!r}")
    v = int(v) if whole else float(v)
    msg = _range_problem(v, key)
    if msg:
        raise ValueError(msg)
    return v


# One checker per `Key.type` (anything else is a float): each returns the normalised value
# or raises ValueError with the message the user sees after the key's location.
_VALUE_CHECKERS = {"bool": _value_bool, "str": _value_str, "choice": _value_str,
                   "formats": _value_formats, "numbers": _value_numbers,
                   "points": _value_points, "int": _value_number}


def _check_value(v, key: Key, where: str):
    """Validate one value against its `Key`; return the normalised value."""
    try:
        return _VALUE_CHECKERS.get(key.type, _value_number)(v, key)
    except ValueError as e:
        raise SceneError(f"{where}: {e}") from None


def check_table(raw, table: str, source: str) -> dict:
    """Check a table's keys (unknown keys, types, ranges); fill defaults."""
    spec = SCHEMA[table]
    shown = f"[{table}]" if table else "top level"
    if not isinstance(raw, dict):
        raise SceneError(f"{source}: {shown}: expected a table, got {raw!r}")
    out = {}
    for k, v in raw.items():
        if k not in spec:
            raise SceneError(f"{source}: {_label(table)}{k}: unknown key{suggest(k, spec)}")
        out[k] = _check_value(v, spec[k], f"{source}: {_label(table)}{k}")
    for k, key in spec.items():
        if k not in out:
            if key.required:
                raise SceneError(f"{source}: {_label(table)}{k}: missing (required)")
            if key.default is not None:
                out[k] = key.default
    return out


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
                allowed.append(" / ".join(f"`{f}`" for f in FORMATS))
            if key.only:
                allowed.append(f"kind = {', '.join(key.only)}")
            shown = "list of numbers" if key.type == "numbers" else key.type
            lines.append(f"| `{k}` | {shown} | {default} | {'; '.join(allowed) or '-'} | "
                         f"{key.doc} |")
    return "\n".join(lines[1:]) + "\n"
