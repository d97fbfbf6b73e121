"""Checks of settings values, for the ``__post_init__`` of the settings
dataclasses: each reads the field ``name`` of ``settings`` and raises
:class:`SettingsError` naming the class, the field and the value when it
does not fit, before any computation uses it (as SciPy's ``least_squares``
checks its arguments before the first evaluation)."""

from __future__ import annotations

import enum
import math
import numbers

import numpy as np

from .errors import SettingsError


def _fail(settings, name, what):
    value = getattr(settings, name)
    raise SettingsError(f"{type(settings).__name__}.{name} must be {what}, not {value!r}.")


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def positive_integer(settings, name: str) -> None:
    """An integer of at least 1."""
    value = getattr(settings, name)
    if not (isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))
            and value >= 1):
        _fail(settings, name, "a positive integer")


def positive_number(settings, name: str, finite: bool = True, optional: bool = False) -> None:
    """A number above zero; finite unless ``finite`` is False (then infinity,
    meaning no limit, is allowed); None too when ``optional``."""
    value = getattr(settings, name)
    if value is None and optional:
        return
    if not (_is_number(value) and value > 0 and (math.isfinite(value) or not finite)):
        what = "a positive finite number" if finite else "a positive number"
        _fail(settings, name, f"None or {what}" if optional else what)


def non_negative_number(settings, name: str) -> None:
    """A finite number of at least zero."""
    value = getattr(settings, name)
    if not (_is_number(value) and value >= 0 and math.isfinite(value)):
        _fail(settings, name, "a finite number of at least 0")


def fraction(settings, name: str) -> None:
    """A number strictly between 0 and 1."""
    value = getattr(settings, name)
    if not (_is_number(value) and 0 < value < 1):
        _fail(settings, name, "a number between 0 and 1 (exclusive)")


def boolean(settings, name: str) -> None:
    """True or False."""
    if not isinstance(getattr(settings, name), (bool, np.bool_)):
        _fail(settings, name, "True or False")


def member(settings, name: str, kind: type[enum.Enum]) -> None:
    """A member of the enum ``kind``. Its values (strings) are not accepted:
    a choice is written as the enum, so that a misspelt one fails where it
    is written."""
    if not isinstance(getattr(settings, name), kind):
        _fail(settings, name, "one of " + ", ".join(f"{kind.__name__}.{m.name}" for m in kind))


def instance(settings, name: str, kind: type) -> None:
    """An instance of ``kind`` (an embedded settings dataclass)."""
    if not isinstance(getattr(settings, name), kind):
        _fail(settings, name, f"an instance of {kind.__name__}")
