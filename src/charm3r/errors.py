"""One exception family for the whole toolkit.

Every error raised on bad user input subclasses :class:`Charm3rError`, which is a
``ValueError``, so callers can catch either.
"""

from __future__ import annotations


class Charm3rError(ValueError):
    """Base class of every error charm3r raises on bad input."""


class GeometryError(Charm3rError):
    """Invalid camera, box or pixel input (non-positive focal length, z <= 0, bad shape)."""


class DataFormatError(Charm3rError):
    """A malformed file. The message names the file and, where known, the line."""

    def __init__(self, message: str, *, path: object = None, line: int | None = None):
        where = ""
        if path is not None:
            where = f"{path}"
            if line is not None:
                where += f":{line}"
            where += ": "
        super().__init__(where + message)
        self.path = path
        self.line = line


class ConfigError(Charm3rError):
    """An unknown, mistyped or out-of-range configuration key or command-line argument."""


class NonFiniteError(Charm3rError):
    """Training met a non-finite loss or gradient (the step was not applied), or a checkpoint holds
    non-finite weights."""


def check_choice(name: str, value, choices) -> None:
    """A :class:`ConfigError` unless ``value`` is one of ``choices``. For configs' ``__post_init__``."""
    if value not in choices:
        raise ConfigError(f"{name} must be one of {tuple(choices)}, got {value!r}")


def check_number(name: str, value, *, gt=None, ge=None, le=None) -> None:
    """A :class:`ConfigError` unless ``value`` is finite (where not None) and within the bounds:
    ``> gt``, ``>= ge``, ``<= le``. For configs' ``__post_init__``."""
    import math
    import operator

    if value is None:
        return
    rules = [(op, bound) for op, bound in ((">", gt), (">=", ge), ("<=", le)) if bound is not None]
    holds = {">": operator.gt, ">=": operator.ge, "<=": operator.le}
    if not (math.isfinite(value) and all(holds[op](value, bound) for op, bound in rules)):
        bounds = [f"{op} {bound}" for op, bound in rules]
        raise ConfigError(f"{name} must be {' and '.join(bounds) or 'finite'}, got {value!r}")
