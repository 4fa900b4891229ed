"""A bracketed, safeguarded root finder for event location that never raises.

diffrax locates an event by a root find of the event condition along the dense output of
the step in which its sign changed, over the bracket `[event_tprev, event_tnext]`. Under
`jax.vmap` every batch element runs that root find, also those without an event (diffrax
gives them a condition that is zero at the bracket's upper end). `optimistix.Bisection`
checks the bracket with `eqx.error_if`, which raises at run time for such elements ("The
root is not contained in [lower, upper]") even with `throw=False`; plain
`optimistix.Newton` has no bracket and can leave it where the condition's derivative is
infinite (the signed square root at the wall corner) or zero (a tangential crossing).

`SafeguardedNewton` keeps a sign bracket, takes a Newton step where it lands strictly
inside the bracket and the derivative is finite and non-zero, and bisects otherwise
(`newton=False`: always bisects). It

- accepts a zero at either end of the bracket (the root is then that end);
- returns a result code instead of raising: an invalid bracket (no sign change, or a
  non-finite condition) is `nonlinear_divergence`, too many iterations
  `nonlinear_max_steps_reached`; diffrax folds the code into the solve's result;
- stops when the bracket or a Newton step is below `atol + rtol*|t|`, or the condition is
  exactly zero.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import PyTree, Scalar

__all__ = ["SafeguardedNewton", "ROUNDING"]

#: An end value this small relative to the other end's counts as a zero (see `init`).
ROUNDING = 1e-6


class _State(eqx.Module):
    lower: Scalar
    upper: Scalar
    width: Scalar
    lower_neg: jax.Array
    done: jax.Array
    bad: jax.Array


class SafeguardedNewton(optx.AbstractRootFinder):
    """Newton's method safeguarded by bisection on a sign bracket (scalar functions).

    **Arguments:**

    - `rtol`, `atol`: the root is accepted once the bracket, or the last Newton step, is
      shorter than `atol + rtol*|t|`.
    - `newton`: `False` bisects only (about 45 iterations for a relative 1e-14). With
      `True` a Newton step is taken only while the bracket at least halves per step, so
      the method never needs more than about twice the iterations of bisection.

    Needs `options=dict(lower=..., upper=...)` (diffrax passes the step's bracket).
    """

    rtol: float
    atol: float
    newton: bool = True
    # equinox lets a ClassVar implement optimistix's `norm: AbstractVar` (mypy does not)
    norm: ClassVar[Callable[[PyTree], Scalar]] = jnp.abs  # type: ignore[misc]  # equinox allows it

    def init(self, fn, y, args, options: dict[str, Any], f_struct, aux_struct, tags):
        del aux_struct, tags
        dtype = f_struct.dtype
        lower = jnp.asarray(options["lower"], dtype)
        upper = jnp.asarray(options["upper"], dtype)
        f_lo, _ = fn(lower, args)
        f_up, _ = fn(upper, args)
        finite = jnp.isfinite(f_lo) & jnp.isfinite(f_up)
        # No sign change where the caller saw one (diffrax decides that an event occurred
        # from the step's end values, the root find evaluates the dense output there) is
        # accepted only where it is a rounding error: the end nearer zero is then within
        # ROUNDING of zero relative to the other, and is the root.
        no_change = (f_lo < 0) == (f_up < 0)
        near_lo = jnp.abs(f_lo) <= ROUNDING * jnp.abs(f_up)
        near_up = jnp.abs(f_up) <= ROUNDING * jnp.abs(f_lo)
        zero_lo = (f_lo == 0) | (no_change & near_lo & ~near_up)
        zero_up = (f_up == 0) | (no_change & near_up)
        zero_end = zero_lo | zero_up
        bad = ~finite | (no_change & ~zero_end)
        # A zero at an end is the root: collapse the bracket onto it (upper end first:
        # diffrax's elements without an event have their zero there).
        root = jnp.where(zero_up, upper, lower)
        lower = jnp.where(zero_end, root, lower)
        upper = jnp.where(zero_end, root, upper)
        # (optimistix checks `terminate` before the first step, with `y = upper`: done at
        # once where that is the root; a zero at the lower end is returned by the first step)
        return _State(lower=lower, upper=upper, width=2.0 * (upper - lower), lower_neg=f_lo < 0,
                      done=zero_up | bad, bad=bad)

    def step(self, fn, y, args, options, state: _State, tags):
        del options, tags
        y = jnp.clip(y, state.lower, state.upper)
        (f, aux), (df, _) = jax.jvp(lambda t: fn(t, args), (y,), (jnp.ones_like(y),))
        same_as_lower = (f < 0) == state.lower_neg
        lower = jnp.where(same_as_lower, y, state.lower)
        upper = jnp.where(same_as_lower, state.upper, y)
        mid = lower + 0.5 * (upper - lower)
        width = upper - lower
        if self.newton:
            ok_df = jnp.isfinite(df) & (df != 0)
            y_newton = y - f / jnp.where(ok_df, df, 1.0)
            # Newton only while it at least halves the bracket per step (rtsafe's rule):
            # at a square-root-type zero (the wall corner) Newton steps overshoot by a
            # factor 2 and would oscillate about the root for hundreds of steps.
            fast = width <= 0.5 * state.width
            inside = ok_df & fast & (y_newton > lower) & (y_newton < upper)
            y_new = jnp.where(inside, y_newton, mid)
            small_step = inside & (jnp.abs(y_newton - y) <= self.atol + self.rtol * jnp.abs(y))
        else:
            y_new = mid
            small_step = jnp.zeros((), bool)
        small_bracket = (upper - lower) <= self.atol + self.rtol * jnp.abs(y)
        collapsed = state.lower == state.upper
        done = state.done | collapsed | (f == 0) | small_step | small_bracket
        # a collapsed bracket is its root; an exact zero stays
        y_new = jnp.where(collapsed, state.lower, jnp.where(f == 0, y, y_new))
        return y_new, _State(lower, upper, width, state.lower_neg, done, state.bad), aux

    def terminate(self, fn, y, args, options, state: _State, tags):
        del fn, y, args, options, tags
        result = optx.RESULTS.where(
            state.bad, optx.RESULTS.nonlinear_divergence, optx.RESULTS.successful
        )
        return state.done, result

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        del fn, args, options, state, tags, result
        return y, aux, {}
