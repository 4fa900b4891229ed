"""The blinking protocol as one value: `Protocol(eps_z, eps_x, theta_z, theta_x, order)`.

Every public map and metric of the project takes the thing it acts on first (`points` or
`rbar`), then a `Protocol`, then `periods`. A protocol is a frozen JAX pytree (an
`equinox.Module`): its four numbers are leaves, so `jax.jit`, `jax.vmap` and `jax.grad` pass
through it (a vmapped protocol is a batch of protocols); `order` is static.

Angles are radians inside; degrees appear only at the user's edge (`Protocol.from_degrees`,
the `*_deg` properties, the CLI and scene files).

A period is a rotation by `theta_z` about z with layer depth `eps_z`, then a rotation by
`theta_x` about x with layer depth `eps_x` (`order="zx"`, the paper's protocol);
`order="xz"` applies the two in the other order.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import numpy as np
from jaxtyping import ArrayLike, Float

from tumbler_ode.core import model

__all__ = ["ORDERS", "Protocol"]

#: The two orders of the rotations in one period.
ORDERS = ("zx", "xz")


def _concrete_scalar(v) -> bool:
    return model.is_concrete(v) and np.ndim(v) == 0


class Protocol(eqx.Module):
    """One period of the blinking protocol.

    **Arguments:**

    - `eps_z`, `eps_x`: the layer depth parameters of the rotations about z and about x, in
      `(0, 1)` (the flowing layer's depth at the centre over the free-surface half-length).
    - `theta_z`, `theta_x`: the rotation angles in radians, `>= 0` (at most
      `model.THETA_MAX`).
    - `order`: `"zx"` (rotate about z, then about x; the default and the paper's protocol)
      or `"xz"`.

    Concrete values are checked when the protocol is made; a bad one raises a one-line
    `ValueError` that names the field. Values inside a caller's `jit`/`vmap` are not checked.

    **Example:**

    ```python
    from tumbler_ode import Protocol, exact
    p = Protocol.symmetric_deg(0.15, 30.0, 60.0)     # the paper's symmetric case
    exact.period_map(points, p, periods=10)
    ```
    """

    eps_z: Float[ArrayLike, "*batch"]
    eps_x: Float[ArrayLike, "*batch"]
    theta_z: Float[ArrayLike, "*batch"]
    theta_x: Float[ArrayLike, "*batch"]
    order: str = eqx.field(static=True, default="zx")

    def __check_init__(self):
        if self.order not in ORDERS:
            raise ValueError(f"order must be one of {ORDERS}, got {self.order!r}")
        for name in ("eps_z", "eps_x", "theta_z", "theta_x"):
            v = getattr(self, name)
            if isinstance(v, bool | np.bool_ | str | bytes) or v is None:
                raise ValueError(f"{name} must be a number, got {v!r}")
        model.check_eps(self.eps_z, "eps_z")
        model.check_eps(self.eps_x, "eps_x")
        model.check_theta(self.theta_z, "theta_z")
        model.check_theta(self.theta_x, "theta_x")

    # --- constructors -------------------------------------------------------------------
    @classmethod
    def from_degrees(cls, eps_z, eps_x, theta_z_deg, theta_x_deg, order: str = "zx"
                     ) -> Protocol:
        """A protocol with its angles given in degrees (as the paper and the CLI give them).

        Out-of-range angles are reported in degrees.
        """
        model.check_theta(theta_z_deg, "theta_z_deg", unit="deg")
        model.check_theta(theta_x_deg, "theta_x_deg", unit="deg")
        return cls(eps_z, eps_x, _deg2rad(theta_z_deg), _deg2rad(theta_x_deg), order)

    @classmethod
    def symmetric(cls, eps, theta_z, theta_x, order: str = "zx") -> Protocol:
        """The paper's case: equal layer depths `eps_z = eps_x = eps`; angles in radians."""
        model.check_eps(eps, "eps")
        return cls(eps, eps, theta_z, theta_x, order)

    @classmethod
    def symmetric_deg(cls, eps, theta_z_deg, theta_x_deg, order: str = "zx") -> Protocol:
        """`Protocol.symmetric` with the angles in degrees."""
        model.check_eps(eps, "eps")
        return cls.from_degrees(eps, eps, theta_z_deg, theta_x_deg, order)

    # --- views --------------------------------------------------------------------------
    @property
    def theta_z_deg(self):
        """`theta_z` in degrees."""
        return _rad2deg(self.theta_z)

    @property
    def theta_x_deg(self):
        """`theta_x` in degrees."""
        return _rad2deg(self.theta_x)

    @property
    def is_symmetric(self) -> bool:
        """Whether the two layer depths are equal (then every shell is invariant)."""
        return bool(np.all(np.asarray(self.eps_z) == np.asarray(self.eps_x)))

    @property
    def eps(self):
        """The common layer depth of a symmetric protocol (`ValueError` otherwise)."""
        if model.is_concrete(self.eps_z) and model.is_concrete(self.eps_x) \
                and not self.is_symmetric:
            raise ValueError(
                f"this needs equal layer depths (eps_z == eps_x: the shells are invariant "
                f"only then), got eps_z={float(self.eps_z)!r}, eps_x={float(self.eps_x)!r}; "
                "for unequal depths use the volume measure (tumbler_ode.analysis.volume)")
        return self.eps_z

    def steps(self) -> tuple[tuple[str, Any, Any], ...]:
        """The rotations of one period in order: `((axis, eps, theta), ...)`."""
        z = ("z", self.eps_z, self.theta_z)
        x = ("x", self.eps_x, self.theta_x)
        return (z, x) if self.order == "zx" else (x, z)

    def check_scalar(self) -> Protocol:
        """Raise a one-line `ValueError` unless every field is a real scalar; returns self."""
        for name in ("eps_z", "eps_x", "theta_z", "theta_x"):
            model.check_scalar(getattr(self, name), name)
        return self

    def to_dict(self) -> dict:
        """Plain floats (radians and degrees) and the order, for JSON, TOML and stores."""
        out: dict[str, float | str] = {
            k: float(getattr(self, k)) for k in ("eps_z", "eps_x", "theta_z", "theta_x")}
        out["theta_z_deg"] = float(self.theta_z_deg)
        out["theta_x_deg"] = float(self.theta_x_deg)
        out["order"] = self.order
        return out

    def __str__(self) -> str:
        if _concrete_scalar(self.eps_z) and _concrete_scalar(self.theta_z) \
                and _concrete_scalar(self.eps_x) and _concrete_scalar(self.theta_x):
            ez, ex = (float(np.asarray(v, np.float64)) for v in (self.eps_z, self.eps_x))
            eps = (f"eps={ez:g}" if self.is_symmetric else f"eps_z={ez:g}, eps_x={ex:g}")
            return (f"Protocol({eps}, theta_z={float(self.theta_z_deg):g} deg, "
                    f"theta_x={float(self.theta_x_deg):g} deg, order={self.order!r})")
        return repr(self)


def _deg2rad(v):
    return np.deg2rad(v) if model.is_concrete(v) else v * (np.pi / 180.0)


def _rad2deg(v):
    return np.rad2deg(v) if model.is_concrete(v) else v * (180.0 / np.pi)
