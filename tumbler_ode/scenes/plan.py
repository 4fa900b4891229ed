"""The plan of a scene: one `Step` per output it asks for, planned by the output's class
(`outputs.OUTPUTS`), in the order of `schema.OUTPUT_KINDS` (`plan_scene`); the plan as
text (`format_plan`) and its cost (`estimate_plan`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

from tumbler_ode import guard
from tumbler_ode.methods.base import CountsSteps
from tumbler_ode.scenes.engine import scene_method, scene_protocol
from tumbler_ode.scenes.outputs import OUTPUTS, PlanContext, Step
from tumbler_ode.scenes.scene import Scene
from tumbler_ode.scenes.schema import OUTPUT_KINDS


def plan_scene(scene: Scene) -> list[Step]:
    """The steps that compute the scene's outputs, and only those (see `Step`): each
    output's `plan`, in the order of `OUTPUT_KINDS`; the steps share one `PlanContext`
    (an orbit search planned by an earlier step is reused by a later one)."""
    ctx = PlanContext.of(scene)
    return [OUTPUTS[k]().plan(scene, ctx) for k in OUTPUT_KINDS if k in scene.outputs]


def format_plan(scene: Scene, steps: Sequence[Step]) -> str:
    """The plan as text (what `tumbler-ode run --dry-run` prints)."""
    s = scene
    head = (f"scene {s.name!r} ({s.source}): theta_z = {s['protocol']['theta_z_deg']:g} deg, "
            f"theta_x = {s['protocol']['theta_x_deg']:g} deg, ")
    if s.flowing_layer and s.eps_z is None:
        head += "zero-thickness layer (eps -> 0: cutting and shuffling)"
    elif s.flowing_layer:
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
    kind = scene.method["kind"]
    method = scene_method(scene)
    if method.is_stochastic and kind not in guard.RATES:
        # no stated SDE rate yet: diffrax's (bench_diffusion.json measures ~2e3 maps/s for
        # heun at dt 0.01, the same order as diffrax's stated 4e3)
        kind = "diffrax"
    big = max(steps, key=lambda st: st.memory) if steps else None
    maps = float(sum(st.maps for st in steps))
    if method.counts_steps:
        # a stated rate per time step (the split scheme's): count the steps, not the rotations
        maps *= cast(CountsSteps, method).steps_per_rotation(scene_protocol(scene))
    return guard.Estimate(maps=maps,
                          memory=float(big.memory if big else 0),
                          method=kind if kind in guard.RATES else "exact",
                          what=f"step {big.name}: {big.stores}" if big else "")
