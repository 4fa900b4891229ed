"""Lists of protocols for a study (`study_params(protocols_deg=...)`), from the command line,
a TOML or CSV file, or the shorthands `diagonal` and `line`.

An item is `(theta_z_deg, theta_x_deg)` (run at every `eps` of the study) or
`(theta_z_deg, theta_x_deg, eps)`; angles in degrees (the user's edge). Every reader
raises `ValueError` with one line naming the item (or file and line) and what is wrong.

- text (`parse_protocols`, the CLI's `--protocols`): items separated by `;`, numbers by
  `,`: `"30,30; 55,55; 80,80,0.1"`;
- TOML (`read_protocols`, `.toml`): one `[[protocol]]` table per item with the keys
  `theta_z_deg`, `theta_x_deg` and optionally `eps`;
- CSV (`read_protocols`, `.csv`): a header naming the columns `theta_z_deg`,
  `theta_x_deg` and optionally `eps` (an empty `eps` cell: every `eps`); lines starting
  with `#` are comments.
"""

from __future__ import annotations

import csv
import os
import tomllib
from collections.abc import Sequence

import numpy as np

__all__ = ["parse_protocols", "read_protocols", "diagonal", "line"]

_KEYS = ("theta_z_deg", "theta_x_deg", "eps")


def _item(vals: Sequence, where: str) -> tuple:
    """One checked item: 2 or 3 finite numbers."""
    if len(vals) not in (2, 3):
        raise ValueError(f"{where}: expected theta_z_deg,theta_x_deg[,eps], got "
                         f"{len(vals)} number(s)")
    try:
        out = tuple(float(v) for v in vals)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: expected numbers theta_z_deg,theta_x_deg[,eps], got "
                         f"{list(vals)!r}") from None
    if not all(np.isfinite(out)):
        raise ValueError(f"{where}: numbers must be finite, got {list(vals)!r}")
    return out


def parse_protocols(text: str, name: str = "--protocols") -> list[tuple]:
    """Items `"tz,tx[,eps]"` separated by `;` (degrees). **Raises:** `ValueError`."""
    items = [t.strip() for t in str(text).split(";")]
    items = [t for t in items if t]
    if not items:
        raise ValueError(f"{name} {text!r}: expected items 'theta_z_deg,theta_x_deg[,eps]' "
                         "separated by ';'")
    return [_item([v.strip() for v in t.split(",")], f"{name} item {k + 1} {t!r}")
            for k, t in enumerate(items)]


def _read_toml(path: str) -> list[tuple]:
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"protocols file {path!r}: not valid TOML ({e})") from None
    extra = sorted(set(doc) - {"protocol"})
    if extra:
        raise ValueError(f"protocols file {path!r}: unknown key(s) {extra}; expected "
                         "[[protocol]] tables")
    tables = doc.get("protocol")
    if not isinstance(tables, list) or not tables:
        raise ValueError(f"protocols file {path!r}: no [[protocol]] table")
    out = []
    for k, t in enumerate(tables):
        where = f"protocols file {path!r}: [[protocol]] {k + 1}"
        bad = sorted(set(t) - set(_KEYS))
        if bad:
            raise ValueError(f"{where}: unknown key(s) {bad}; expected {list(_KEYS)}")
        missing = [key for key in _KEYS[:2] if key not in t]
        if missing:
            raise ValueError(f"{where}: missing {', '.join(missing)}")
        if isinstance(t.get("eps"), bool) or any(isinstance(t[key], bool) for key in _KEYS[:2]):
            raise ValueError(f"{where}: expected numbers, got {t!r}")
        out.append(_item([t[key] for key in _KEYS if key in t], where))
    return out


def _read_csv(path: str) -> list[tuple]:
    with open(path, newline="") as f:
        rows = [(n, r) for n, r in enumerate(csv.reader(f), 1)
                if r and not r[0].lstrip().startswith("#") and any(c.strip() for c in r)]
    if not rows:
        raise ValueError(f"protocols file {path!r}: empty (expected a header "
                         "theta_z_deg,theta_x_deg[,eps] and one row per protocol)")
    header = [c.strip() for c in rows[0][1]]
    if header[:2] != list(_KEYS[:2]) or header[2:] not in ([], ["eps"]):
        raise ValueError(f"protocols file {path!r} line {rows[0][0]}: the header must be "
                         f"theta_z_deg,theta_x_deg[,eps], got {','.join(header)!r}")
    out = []
    for n, r in rows[1:]:
        cells = [c.strip() for c in r]
        if len(cells) != len(header):
            raise ValueError(f"protocols file {path!r} line {n}: expected {len(header)} "
                             f"values, got {len(cells)}")
        if len(cells) == 3 and not cells[2]:
            cells = cells[:2]
        out.append(_item(cells, f"protocols file {path!r} line {n}"))
    if not out:
        raise ValueError(f"protocols file {path!r}: a header and no protocol")
    return out


def read_protocols(path: str | os.PathLike) -> list[tuple]:
    """The protocols of a `.toml` or `.csv` file (see the module). **Raises:** `ValueError`
    for a missing file, another suffix or a bad entry (one line naming it)."""
    p = os.fspath(path)
    if not os.path.isfile(p):
        raise ValueError(f"protocols file {p!r}: no such file")
    suffix = os.path.splitext(p)[1].lower()
    if suffix == ".toml":
        return _read_toml(p)
    if suffix == ".csv":
        return _read_csv(p)
    raise ValueError(f"protocols file {p!r}: expected a .toml or .csv file")


def diagonal(theta_deg: Sequence[float], eps: float | None = None) -> list[tuple]:
    """The symmetric family `theta_z = theta_x = t` for each `t` of `theta_deg` (degrees),
    at `eps` (default: every `eps` of the study)."""
    tail = () if eps is None else (float(eps),)
    return [(float(t), float(t)) + tail for t in theta_deg]


def line(start_deg: Sequence[float], stop_deg: Sequence[float], n: int,
         eps: float | None = None) -> list[tuple]:
    """`n >= 2` protocols equispaced on the segment from `(theta_z, theta_x) = start_deg`
    to `stop_deg` (degrees, both ends included), at `eps` (default: every `eps`).

    **Raises:** `ValueError` unless `n` is a whole number >= 2 and the ends are pairs."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 2:
        raise ValueError(f"a line of protocols needs a whole number n >= 2 of points, got {n!r}")
    a = np.asarray(_item(start_deg, "line start")[:2] if len(start_deg) == 2 else (), float)
    b = np.asarray(_item(stop_deg, "line stop")[:2] if len(stop_deg) == 2 else (), float)
    if a.shape != (2,) or b.shape != (2,):
        raise ValueError(f"a line of protocols runs between two (theta_z_deg, theta_x_deg) "
                         f"pairs, got {list(start_deg)!r} and {list(stop_deg)!r}")
    tail = () if eps is None else (float(eps),)
    return [tuple(float(round(v, 12)) for v in a + (b - a) * k / (n - 1)) + tail
            for k in range(n)]
