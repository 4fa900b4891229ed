"""The `Scene` value (a validated scene file: its tables, defaults filled in, and the values
derived from them) and its tracers (`tracer_points`, `n_tracers`, `grid_points`).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from tumbler_ode.analysis import volume
from tumbler_ode.core import shells
from tumbler_ode.core.protocol import Protocol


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


def n_tracers(scene: Scene) -> int:
    """The number of the scene's tracers."""
    tr = scene.tracers
    if tr["kind"] == "shell":
        return tr["N"] ** 2 * tr["M"] ** 2
    if tr["kind"] == "volume":
        return tr["K"] * tr["N"] ** 2 * tr["Mr"] * tr["M"] ** 2
    if tr["kind"] == "points":
        return len(tr["points"])
    return len(grid_points(tr["n"], tr["r_max"]))


def tracer_points(scene: Scene):
    """`(points, gray)` of the scene's tracers (`gray` is `None` except for a shell or the
    volume: `volume.seed_volume_tracers`, gray where `x >= 0`)."""
    tr = scene.tracers
    if tr["kind"] == "shell":
        pts, gray = shells.seed_tracers(tr["rbar"], scene.eps_z, tr["N"], tr["M"])
        return np.asarray(pts), np.asarray(gray)
    if tr["kind"] == "volume":
        # the seeding reads only the layer depths: the angles are placeholders
        # (a volume scene has the flowing layer: its parse rules check it)
        assert scene.eps_z is not None and scene.eps_x is not None
        depths = Protocol(scene.eps_z, scene.eps_x, 0.0, 0.0)
        pts, gray, _ = volume.seed_volume_tracers(depths, tr["K"], tr["N"], tr["M"], tr["Mr"])
        return np.asarray(pts), np.asarray(gray)
    if tr["kind"] == "points":
        return np.asarray(tr["points"], dtype=np.float64), None
    return grid_points(tr["n"], tr["r_max"]), None
