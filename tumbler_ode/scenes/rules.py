"""What a consistency rule of a scene works with: `Given` (the file, the keys it gave, the
method's family, and the error of a rule) and copies of tables (`with_table`, `without`,
`defaults`, `with_output`). A rule takes the scene's tables and a `Given` and returns the
tables normalised: a new dict where it changes something, its argument never mutated.
"""

from __future__ import annotations

import dataclasses
from typing import NoReturn

from tumbler_ode.scenes.schema import SceneError


@dataclasses.dataclass(frozen=True)
class Given:
    """What the rules need besides the tables: the file (`source`, for the messages), the
    keys the file gave, per table (`given`: `"method"`, `"outputs.pattern"`, ...), and for
    the outputs' rules the family of the scene's method (`family`: `"exact"` for the exact
    map and the PWI, `"sde"` for a diffusion method, `"diffrax"` or `"scipy"`) and whether
    it is the PWI (`pwi`)."""

    source: str
    given: dict
    family: str = ""
    pwi: bool = False

    def __call__(self, table: str) -> set:
        """The keys the file gave in `table`."""
        return self.given.get(table, set())

    def err(self, where: str, msg: str) -> NoReturn:
        """Raise the scene's `SceneError`: `"<file>: <where>: <msg>"`."""
        raise SceneError(f"{self.source}: {where}: {msg}")


def with_table(d: dict, table: str, new: dict) -> dict:
    """A copy of the tables `d` with `table` replaced by `new` (the others shared)."""
    return {**d, table: new}


def without(table: dict, *keys: str) -> dict:
    """A copy of `table` without `keys`."""
    return {k: v for k, v in table.items() if k not in keys}


def defaults(table: dict, **values) -> dict:
    """A copy of `table` with `values` added where absent (in order, at the end)."""
    return {**table, **{k: v for k, v in values.items() if k not in table}}


def with_output(d: dict, name: str, new: dict) -> dict:
    """A copy of the tables `d` with the output table `[outputs.NAME]` replaced by `new`."""
    return with_table(d, "outputs", {**d["outputs"], name: new})
