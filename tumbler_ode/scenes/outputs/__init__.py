"""The outputs of a scene: one final `Output` class per output kind, one file per family
over a small base (`base`: `Step`, `PlanContext`, `Output`), and the registry `OUTPUTS`
(the name of `[outputs.NAME]` -> its class).

Adding an output: a class in its family's file (or a new file) with `name`, `check` (its
rules on the scene's tables), `plan` and `run`, its keys in `schema.SCHEMA`
(`"outputs.NAME"`), and a line in `OUTPUTS` below.
"""

from __future__ import annotations

from tumbler_ode.scenes.outputs.base import Output, PlanContext, Step, search_maps
from tumbler_ode.scenes.outputs.comparison import Comparison
from tumbler_ode.scenes.outputs.exceptional_set import ExceptionalSet
from tumbler_ode.scenes.outputs.ftle import FTLE
from tumbler_ode.scenes.outputs.intensity import Intensity
from tumbler_ode.scenes.outputs.orbits import Branch, Manifolds, Orbits
from tumbler_ode.scenes.outputs.peclet import Peclet
from tumbler_ode.scenes.outputs.positions import Pattern, Poincare, Trajectories
from tumbler_ode.scenes.outputs.segregation import SegregationOutput, segregation_method

#: `[outputs.NAME]` -> its `Output` class, in the order of `schema.OUTPUT_KINDS` (the order
#: in which a plan runs its steps and `parse_scene` applies the outputs' rules).
OUTPUTS: dict[str, type[Output]] = {c.name: c for c in (
    Intensity,
    Pattern,
    Poincare,
    Trajectories,
    FTLE,
    Comparison,
    Peclet,
    SegregationOutput,
    ExceptionalSet,
    Orbits,
    Branch,
    Manifolds,
)}

__all__ = [
    "OUTPUTS", "Output", "PlanContext", "Step", "search_maps", "segregation_method",
    "Intensity", "Pattern", "Poincare", "Trajectories", "FTLE", "Comparison", "Peclet",
    "SegregationOutput", "ExceptionalSet", "Orbits", "Branch", "Manifolds",
]
