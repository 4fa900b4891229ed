"""Scenes: declarative experiments in TOML, validated, planned and run.

The package: `schema` (the one SCHEMA), `scene` (the `Scene` value and its tracers),
`rules` (what a consistency rule works with), `parse` (reading and checking a scene: small
rules, each returning a normalised copy), `engine` (the scene's protocol and method, and
the engine that advances its points), `outputs` (a package: one final class per output
kind, with `check`, `plan` and `run`, one file per family, and the registry `OUTPUTS`),
`plan` (the steps, as text, and their cost), `run` (the atomic output folder and the
manifest).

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
2. `plan_scene` turns the scene into a list of `Step`s, one per output, each planned by
   the output's class (`OUTPUTS`: `Output.plan`) and saying what it computes, why, how
   many single-rotation maps it costs, what it keeps in memory, whether it needs an
   integrator, and which files it writes. An intensity-only scene streams `I(n)` (no
   trajectory is ever stored); a pattern keeps only the final positions; a Poincare
   section advects only its seed points; an exact-only scene never imports or compiles
   an integrator; a comparison runs both the exact map and the integrator.
3. `run_scene` executes the plan into a fresh temporary folder (each step by
   `step.output.run`, which writes exactly the step's planned files), writes `manifest.json`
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

from tumbler_ode.scenes.engine import scene_method, scene_protocol
from tumbler_ode.scenes.outputs import OUTPUTS, Output, PlanContext, Step
from tumbler_ode.scenes.parse import apply_overrides, load_scene, parse_scene
from tumbler_ode.scenes.plan import estimate_plan, format_plan, plan_scene
from tumbler_ode.scenes.run import RunResult, remove_stale_partials, run_scene
from tumbler_ode.scenes.scene import Scene, grid_points, n_tracers, tracer_points
from tumbler_ode.scenes.schema import OUTPUT_KINDS, SCHEMA, Key, SceneError, schema_reference

__all__ = [
    "SceneError",
    "Key",
    "SCHEMA",
    "OUTPUT_KINDS",
    "Scene",
    "Step",
    "Output",
    "OUTPUTS",
    "RunResult",
    "load_scene",
    "parse_scene",
    "apply_overrides",
    "plan_scene",
    "format_plan",
    "run_scene",
    "schema_reference",
    "grid_points",
    "scene_method",
    "scene_protocol",
    "PlanContext",
    "estimate_plan",
    "remove_stale_partials",
    "n_tracers",
    "tracer_points",
]
