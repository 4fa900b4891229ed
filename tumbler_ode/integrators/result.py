"""The one result type of every method: points and per-point statistics (`IntegrationResult`).

Every method of `tumbler_ode.methods` returns an `IntegrationResult` from `rotate`,
`period_map` and `trajectory`; the stochastic methods (`SDE`, `Split`, `Segregation`) fill
the optional fields of their own statistics as well. The result codes are shared: 0
success; 1..99 the diffrax `RESULTS` index of a failing segment; 100 and above the
invariant checks of the integrators (the same checks, with the same tolerances, in diffrax
and scipy). A failed point is NaN in `points` and carries its code in `result`;
`messages()` says what went wrong in words.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import diffrax
import numpy as np

__all__ = [
    "CODE_TOO_MANY_SEGMENTS",
    "CODE_LAYER_TIME",
    "CODE_BULK_TIME",
    "CODE_OUTSIDE",
    "CODE_WRONG_REGION",
    "CODE_NOT_LOCATED",
    "CODE_LABEL",
    "CODE_NONFINITE",
    "CODE_TOO_MANY_EVALUATIONS",
    "CODE_SOLVER",
    "CODE_ERROR_ESTIMATE",
    "BOUND_FACTOR",
    "error_bound",
    "EVENT_CODE",
    "RESULT_MESSAGES",
    "IntegrationResult",
    "STOCHASTIC_FIELDS",
    "empty_result",
    "combine",
    "points_only",
]

EVENT_CODE = diffrax.RESULTS._name_to_item["event_occurred"]._value
CODE_TOO_MANY_SEGMENTS = 100
CODE_LAYER_TIME = 101
CODE_BULK_TIME = 102
CODE_OUTSIDE = 103
CODE_WRONG_REGION = 104
CODE_NOT_LOCATED = 105
CODE_LABEL = 106
CODE_NONFINITE = 107
CODE_TOO_MANY_EVALUATIONS = 108
CODE_SOLVER = 109
CODE_ERROR_ESTIMATE = 110

#: The constant C of the stated error bound (`error_bound`).
BOUND_FACTOR = 30.0


def error_bound(tol, theta, eps, xp=np):
    """The stated error bound of a successful integrated rotation by `theta` (radians) with
    layer depth `eps` at tolerance `tol = max(rtol, atol)`:

        B = 30 sqrt(max(rtol, atol)) (1 + theta/pi) / sqrt(1 - eps^2)

    (docs/MODEL.md, "Integrators at the hard places", has the argument). `sqrt(tol)`: at the
    wall corners and at tangential crossings the map depends on the orbit label to the
    power 1/2; `1 + theta/pi`: each orbit passes the corners (and its tangential crossings)
    about once per `pi` of rotation and each passage adds its own `O(sqrt(tol))` (linear
    in theta where the label errors do not drift one way: the in-loop estimate's shear term
    flags a drift, whose phase error grows quadratically);
    `1/sqrt(1 - eps^2)`: a bulk arc's curvature exceeds the boundary's by `(1 - eps^2)/eps`,
    so a crossing's position along the boundary is `1/sqrt(1 - eps^2)` worse conditioned as
    the layer fills the section. The same formula in the integrators' in-loop check, the
    validation and the tests. `xp`: `numpy` or `jax.numpy`."""
    return BOUND_FACTOR * xp.sqrt(tol) * (1.0 + theta / np.pi) / xp.sqrt(1.0 - eps * eps)


#: Message for each result code of `IntegrationResult.result`.
RESULT_MESSAGES = {0: "successful"}
RESULT_MESSAGES.update(
    {
        i: "diffrax: " + m.split("\n")[0]
        for i, m in enumerate(diffrax.RESULTS._index_to_message)
        if i not in (0, EVENT_CODE)
    }
)
RESULT_MESSAGES.update({
    CODE_TOO_MANY_SEGMENTS:
        "more region segments than max_segments or than the bound 2*ceil(theta/(eps*pi)) + 4",
    CODE_LAYER_TIME:
        "a layer passage did not last eps*pi (a crossing was missed, or the solve stalled)",
    CODE_BULK_TIME: "a bulk arc lasted longer than pi (a crossing was missed)",
    CODE_OUTSIDE: "the point left the half ball or rose above the free surface",
    CODE_WRONG_REGION:
        "a segment ended outside the region it was integrated in (a crossing was missed)",
    CODE_NOT_LOCATED:
        "the crossing was not located (it does not lie on the boundary, or Newton in time "
        "from the step end did not converge)",
    CODE_LABEL: "the orbit label changed along a segment (the solve left its orbit)",
    CODE_NONFINITE: "the solve returned a non-finite point",
    CODE_TOO_MANY_EVALUATIONS: "too many right-hand-side evaluations in one rotation",
    CODE_SOLVER: "the solver failed (scipy solve_ivp status < 0)",
    CODE_ERROR_ESTIMATE:
        "the a-posteriori error estimate (orbit-label jumps and passage-time defects summed "
        "over the rotation) exceeded its share of the stated error bound",
})

_INT_FIELDS = ("result", "accepted_steps", "rejected_steps", "nfev", "njev", "crossings",
               "segments", "retries")
_MAX_FIELDS = ("crossing_residual", "passage_error")
#: The optional statistics of the stochastic methods (`None` for the others).
STOCHASTIC_FIELDS = ("reflections", "layer_fraction", "layer_steps", "refused", "jumps",
                     "outside", "species", "steps", "iterations", "peclet")


class IntegrationResult(NamedTuple):
    """Points and per-point statistics (arrays of shape `(...)` for points of shape
    `(..., 3)`; summed over segments, rotations and periods). NumPy throughout.

    - `points`: the points after the map, shape `(..., 3)`; NaN where the solve failed;
    - `success`: `True` where every segment succeeded;
    - `result`: result code (0: success; see `RESULT_MESSAGES`);
    - `accepted_steps`, `rejected_steps`: solver steps (fixed-step solvers and scipy
      reject none that they report; the exact map takes none);
    - `nfev`: right-hand-side evaluations (-1 where the solver does not report them);
    - `njev`: Jacobian evaluations (implicit scipy methods; 0 otherwise);
    - `crossings`: located layer/bulk boundary crossings (0 with `events=False`);
    - `segments`: region segments integrated;
    - `crossing_residual`: the largest `|y + delta|` at a located crossing (0 if none);
    - `passage_error`: the largest relative deviation `|duration / (eps*pi) - 1|` of a
      full layer passage from the model's `eps*pi` (0 if none, or not measured);
    - `retries`: segments solved again at a tighter tolerance after breaking an invariant;
    - `wall_time`: seconds of the whole call (a float);
    - `details`: free-text detail of failed points (`"point i: ..."`), where the method
      has more to say than its code.

    The statistics of the stochastic methods (`None` for the other methods):

    - `reflections` (SDE): per tracer, steps that ended outside the half ball and were
      reflected;
    - `layer_fraction` (SDE): per tracer, the fraction of steps that started in a layer;
    - `layer_steps` (split, segregation): per tracer, diffusion steps taken in a layer;
    - `refused` (split): per tracer, diffusion steps refused by the Metropolis acceptance;
    - `jumps` (segregation): per tracer, exact bulk advances over several steps;
    - `outside`: per tracer, steps that ended outside the half ball (0 by construction);
    - `species` (segregation): the species of each tracer (1 large, 0 small);
    - `steps`: grid steps per tracer in all (an int; the cost unit);
    - `iterations` (split, segregation): synchronous loop iterations in all (an int);
    - `peclet` (segregation): the segregation Péclet numbers of the z- and the x-rotation.

    A `trajectory`'s `points` have shape `(periods + 1, ..., 3)`; its statistics are those
    of the points, shape `(...)`.
    """

    points: np.ndarray
    success: np.ndarray
    result: np.ndarray
    accepted_steps: np.ndarray
    rejected_steps: np.ndarray
    nfev: np.ndarray
    crossings: np.ndarray
    segments: np.ndarray
    crossing_residual: np.ndarray
    passage_error: np.ndarray
    retries: np.ndarray
    njev: np.ndarray | None = None
    wall_time: float = 0.0
    details: tuple[str, ...] = ()
    reflections: np.ndarray | None = None
    layer_fraction: np.ndarray | None = None
    layer_steps: np.ndarray | None = None
    refused: np.ndarray | None = None
    jumps: np.ndarray | None = None
    outside: np.ndarray | None = None
    species: np.ndarray | None = None
    steps: int | None = None
    iterations: int | None = None
    peclet: tuple[float, float] | None = None

    def messages(self) -> list[str]:
        """One line per failed point: `"point i: message"`."""
        flat = np.asarray(self.result).ravel()
        return [
            f"point {i}: {RESULT_MESSAGES.get(int(c), f'code {int(c)}')}"
            for i, c in enumerate(flat)
            if c != 0
        ]

    @property
    def failures(self) -> int:
        """Number of failed points."""
        return int(np.sum(~np.asarray(self.success)))

    def to_dict(self) -> dict:
        """Plain Python (lists and numbers) for JSON: every field (the stochastic ones
        where set), plus `messages`."""
        d = {}
        for k, v in self._asdict().items():
            if v is None and k in STOCHASTIC_FIELDS:
                continue
            d[k] = np.asarray(v).tolist() if isinstance(v, np.ndarray) else (
                list(v) if isinstance(v, tuple) else v)
        d["messages"] = self.messages()
        return d

    def raise_on_failure(self, what: str) -> IntegrationResult:
        """Raise `RuntimeError` naming `what` and the first failures, if any point failed."""
        if not np.all(self.success):
            msgs = list(self.details) or self.messages()
            raise RuntimeError(f"{what} failed for {self.failures} of {np.size(self.success)} "
                               "points: " + "; ".join(msgs[:3]))
        return self


def empty_result(points) -> IntegrationResult:
    """A successful result with zero cost for `points` (the exact and rigid maps)."""
    p = np.asarray(points, dtype=np.float64)
    lead = p.shape[:-1]
    z = np.zeros(lead, dtype=np.int64)
    f = np.zeros(lead, dtype=np.float64)
    return IntegrationResult(p, np.ones(lead, bool), z, z, z, z, z, z, f, f, z, z, 0.0, ())


def combine(a: IntegrationResult, b: IntegrationResult, alive=None) -> IntegrationResult:
    """`b` run after `a` (on the points `alive` of `a`, all if `None`): counts summed,
    residuals maximised, the first failure's code kept, `b`'s points."""
    if alive is None:
        alive = np.ones(np.shape(a.success), bool)

    def full(v, fill):
        out = np.full(np.shape(a.success), fill, dtype=np.asarray(v).dtype)
        out[alive] = v
        return out

    kw: dict[str, Any] = {}
    for k in _INT_FIELDS:
        av = getattr(a, k) if getattr(a, k) is not None else np.zeros(np.shape(a.success), int)
        bv = getattr(b, k) if getattr(b, k) is not None else np.zeros(np.shape(b.success), int)
        if k == "result":
            kw[k] = np.where(av != 0, av, full(bv, 0))
        elif k == "nfev":
            bf = full(bv, 0)
            kw[k] = np.where((av < 0) | (bf < 0), -1, av + bf)
        else:
            kw[k] = av + full(bv, 0)
    for k in _MAX_FIELDS:
        kw[k] = np.maximum(getattr(a, k), full(getattr(b, k), 0.0))
    pts = np.full(np.shape(a.points), np.nan)
    pts[alive] = b.points
    success = kw["result"] == 0
    pts[~success] = np.nan
    return IntegrationResult(points=pts, success=success, wall_time=a.wall_time + b.wall_time,
                             details=tuple(a.details) + tuple(b.details), **kw)


def points_only(rotate_with_stats, period_map_with_stats):
    """The points-only forms `rotate(points, axis, eps, theta, **options)` and
    `period_map(points, protocol, periods=1, **options)` of an integrator module's
    `*_with_stats` functions: NumPy float64 points, same shape; `RuntimeError` if a solve
    failed (the one return rule of both integrators)."""

    def rotate(points, axis: str, eps, theta, **options):
        """`rotate_with_stats(...).points`: the rotated points (NumPy float64, same shape);
        raises `RuntimeError` if a solve failed."""
        options["raise_on_failure"] = True
        return rotate_with_stats(points, axis, eps, theta, **options).points

    def period_map(points, protocol, periods: int = 1, **options):
        """`period_map_with_stats(...).points`: the points after `periods` periods (NumPy
        float64, same shape); raises `RuntimeError` if a solve failed."""
        options["raise_on_failure"] = True
        return period_map_with_stats(points, protocol, periods, **options).points

    mod = rotate_with_stats.__module__
    for f in (rotate, period_map):
        f.__module__ = mod
    return rotate, period_map
