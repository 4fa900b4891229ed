"""The base of the scene outputs: `Step` (one step of a plan), `PlanContext` (what the
steps of one plan share), the abstract `Output`, and the pieces the outputs share (memory
and search estimates, figure files, titles, saving a planned figure).

The pattern is scipy's `_ivp` / diffrax's: a small abstract base (`Output`) and final
subclasses, one file per output family. `Output.check(d, g)` holds the output's rules on
the scene's tables; `Output.plan(scene, ctx)` returns the output's `Step` (what it computes
and why, its method, points and periods, its cost in single-rotation maps, what it keeps in
memory, whether it runs an integrator, the files it writes); `Output.run(step, scene, eng,
tmp)` consumes that step: it writes exactly `step.files` into `tmp` (the runner checks) and
returns a summary for the manifest, and the manifest's cost of the step is `step.maps`.
The plan is the only description of a step. The figures are drawn by `tumbler_ode.plotting`
(`*_figure`); the outputs compute what they show.
"""

from __future__ import annotations

import abc
import dataclasses
from pathlib import Path
from typing import ClassVar

import numpy as np

from tumbler_ode.analysis import periodic_orbits
from tumbler_ode.scenes.engine import Engine, scene_protocol
from tumbler_ode.scenes.rules import Given, defaults, with_output
from tumbler_ode.scenes.scene import Scene, n_tracers
from tumbler_ode.scenes.schema import FORMATS, SCHEMA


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
      temporaries of the map, kept trajectories, curves);
    - `output`: the `Output` that planned the step and runs it (not part of `as_dict`).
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
    output: Output | None = dataclasses.field(default=None, compare=False, repr=False)

    def as_dict(self) -> dict:
        """The step as plain data (what the manifest's `plan` records)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name != "output"}

    def path(self, tmp: Path, name: str) -> Path:
        """`tmp / name` for one of the step's planned files (`RuntimeError` for a file the
        plan does not list)."""
        if name not in self.files:
            raise RuntimeError(f"step {self.name}: {name} is not one of its planned files "
                               f"({', '.join(self.files)})")
        return Path(tmp) / name

    def formats(self, stem: str) -> tuple[str, ...]:
        """The image formats of the planned figure `stem` (`()`: no figure planned)."""
        return tuple(f.rsplit(".", 1)[1] for f in self.files
                     if f.rsplit(".", 1)[0] == stem and f.rsplit(".", 1)[1] in FORMATS)


@dataclasses.dataclass
class PlanContext:
    """What the steps of one plan share: the engine (the scene's method and protocol), its
    description and whether it integrates, the tracer count, and the orbit searches planned
    so far (a later orbit output reuses an earlier search)."""

    scene: Scene
    engine: Engine
    how: str
    integrated: bool
    n_tracers: int
    searched: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def of(cls, scene: Scene) -> PlanContext:
        eng = Engine(scene)
        return cls(scene, eng, eng.describe(), eng.method.integrated, n_tracers(scene))

    def search(self, k: int, seeds: int, iterations: int = 30,
               tol: float = 1e-12) -> tuple[int, str]:
        """The maps and the description of the orbit search of periods `1..k` (0 maps when
        an earlier step of the plan searches as far with the same settings)."""
        key = (seeds, iterations, tol)
        if self.searched.get(key, 0) >= k:
            return 0, "the orbit search of an earlier step (reused)"
        self.searched[key] = k
        return search_maps(seeds, iterations, range(1, k + 1)), (
            f"an orbit search of periods 1..{k} ({seeds} seeds x 8 SD matrices x 2 betas, "
            f"{iterations} Davidchack-Lai + Newton steps)")


class Output(abc.ABC):
    """One output kind (`[outputs.NAME]`): `plan` returns its `Step`, `run` consumes it.

    Subclasses are final and stateless; `name` is the key of `[outputs.NAME]`; `check`
    holds the output's rules (`parse_scene` applies it)."""

    name: ClassVar[str]
    #: Whether the output runs `periods` periods (its table's `periods`, checked by `check`).
    runs_periods: ClassVar[bool] = True
    #: Whether the output is drawn on a shell by a deterministic map (`check` refuses the
    #: PWI, a diffusion method and volume tracers: `need_deterministic_shell`).
    deterministic_shell: ClassVar[bool] = False

    def spec(self, scene: Scene) -> dict:
        """The output's table as parsed (defaults filled in)."""
        return scene.outputs[self.name]

    def make_step(self, computes: str, method: str, points: int, periods: int, maps: int,
             stores: str, integrator: bool, files: tuple[str, ...], memory: int) -> Step:
        """The output's `Step` (`why`: its table)."""
        return Step(self.name, computes, f"[outputs.{self.name}]", method, int(points),
                    int(periods), int(maps), stores, bool(integrator), tuple(files),
                    int(memory), output=self)

    def check(self, d: dict, g: Given) -> dict:
        """The output's own consistency rules on the scene's tables `d` (after the rules of
        the method and the tracers; `g`: the keys given, the method's family, the error):
        **returns** the tables normalised (a new dict where it changes something, `d` never
        mutated), **raises** `SceneError` through `g.err`. The base: `periods` (default
        `[protocol] periods`) within the output's range, for an output that runs periods
        (`runs_periods`), after `need_deterministic_shell` for a `deterministic_shell` output."""
        if self.deterministic_shell:
            self.need_deterministic_shell(d, g)
        if not self.runs_periods:
            return d
        spec = defaults(d["outputs"][self.name], periods=d["protocol"]["periods"])
        lo = SCHEMA[f"outputs.{self.name}"]["periods"].lo
        if spec["periods"] < lo:
            src = "here" if "periods" in g(f"outputs.{self.name}") else "[protocol] periods"
            g.err(f"[outputs.{self.name}] periods", f"must be >= {lo:g}, got "
                  f"{spec['periods']} (from {src})")
        return with_output(d, self.name, spec)

    def need_deterministic_shell(self, d: dict, g: Given) -> None:
        """Not with the PWI, a diffusion method or volume tracers: shell tracers (the
        outputs drawn on a shell by a deterministic map)."""
        self.refuse_pwi(g)
        self.refuse_sde(d, g)
        self.refuse_volume(d, g)
        self.need_shell(d, g)

    def refuse_pwi(self, g: Given) -> None:
        """The output is not available with the PWI."""
        if g.pwi:
            g.err(f"[outputs.{self.name}]", "not available with [method] kind = 'pwi': it "
                  "supports trajectories, poincare and exceptional_set")

    def refuse_sde(self, d: dict, g: Given) -> None:
        """The output is not available with a diffusion method."""
        if g.family == "sde":
            g.err(f"[outputs.{self.name}]", f"not available with [method] kind = "
                  f"{d['method']['kind']!r}: it supports intensity, peclet, trajectories "
                  "and poincare")

    def refuse_volume(self, d: dict, g: Given) -> None:
        """The output is not available with volume tracers."""
        if d["tracers"]["kind"] == "volume":
            g.err(f"[outputs.{self.name}]", "not available with [tracers] kind = 'volume': it "
                  "supports intensity, peclet and trajectories")

    def need_shell(self, d: dict, g: Given) -> None:
        """The output needs shell tracers."""
        kind = d["tracers"]["kind"]
        if kind != "shell":
            g.err(f"[outputs.{self.name}]", f"needs shell tracers ([tracers] kind = 'shell'), "
                  f"got {kind!r}")

    @abc.abstractmethod
    def plan(self, scene: Scene, ctx: PlanContext) -> Step:
        """The step that computes this output of `scene`."""

    @abc.abstractmethod
    def run(self, step: Step, scene: Scene, eng: Engine, tmp: Path) -> dict:
        """Compute `step` with the engine `eng`, write exactly `step.files` into `tmp`.

        **Returns:** the step's summary (JSON-able; recorded in the manifest)."""



def mem_points(n: int) -> int:
    """Bytes of `n` positions with the temporaries of a batched map (~8 copies)."""
    return int(n) * 3 * 8 * 8


def search_maps(seeds: int, iterations: int, periods) -> int:
    """Single-rotation maps of the orbit search of `periods` (`periodic_orbits.search_estimate`)."""
    return int(periodic_orbits.search_estimate(seeds, iterations, periods).maps)


def figure_files(stem: str, formats) -> tuple[str, ...]:
    """The file names of figure `stem` in `formats`."""
    return tuple(f"{stem}.{f}" for f in formats)


def scene_title(scene: Scene, what: str, n) -> str:
    """`"<scene>, <what>: θz = .., θx = .., R̄ = .., ε = .., n = .."` (`plotting.param_title`)."""
    from tumbler_ode import plotting  # heavy: matplotlib, imported only when a figure is drawn

    tr = scene.tracers
    rbar = tr.get("rbar") if tr.get("kind") == "shell" else None
    pwi = scene.flowing_layer and scene.eps_z is None   # the zero-thickness limit
    if pwi:
        what += r", $\epsilon \to 0$"
    return plotting.param_title(rbar, scene_protocol(scene), n,
                                layer=scene.flowing_layer and not pwi,
                                prefix=f"{scene.name}, {what}")


def save_fig(fig, tmp: Path, stem: str, formats) -> list[str]:
    """Save `fig` as `tmp/stem.<format>` for each of `formats` (`plotting.save_figure`).
    **Returns:** the file names written."""
    from tumbler_ode import plotting  # heavy: matplotlib, imported only when a figure is drawn

    return [p.name for p in plotting.save_figure(fig, tmp / stem, formats=tuple(formats))]


def save_planned(step: Step, fig, tmp: Path, stem: str) -> None:
    """Save `fig` in the formats the plan lists for `stem` (and close it)."""
    save_fig(fig, tmp, stem, step.formats(stem))


def subset(n: int, m: int) -> np.ndarray:
    """At most `m` indices of `0..n-1`, evenly spread (the first and the last included)."""
    return np.unique(np.linspace(0, n - 1, min(n, m)).round().astype(int))
