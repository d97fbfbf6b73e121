"""Overrides of a block specification as JSON holds them: numbers, strings,
lists, and the cameras, passes and DEMs as lists of objects with the fields
of their own specs (``{"passes": [{"name": "P1", "cross_offset": -9000}]}``).

Units are those of the specifications (:class:`block.BlockSpec`): degrees,
metres, metres above the WGS84 ellipsoid, pixels."""

from __future__ import annotations

import math
from dataclasses import MISSING, fields, replace

from ..errors import SettingsError
from .block import BlockSpec, CameraSpec, PassSpec
from .terrain import DemSpec

#: The fields of a BlockSpec that hold specifications of their own.
NESTED = {"cameras": CameraSpec, "passes": PassSpec, "dems": DemSpec}


def with_overrides(spec: BlockSpec, overrides) -> BlockSpec:
    """``spec`` with the fields of the JSON object ``overrides`` (a dict)
    replaced; each value must have the kind of the field it replaces.

    Raises SettingsError naming the field at fault (``passes[1].name``) and
    what it takes."""
    if not isinstance(overrides, dict):
        raise SettingsError("The overrides must be a JSON object such as {\"n_tp\": 100}, "
                            f"not {type(overrides).__name__}.")
    known = {f.name for f in fields(spec)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise SettingsError(f"The overrides name unknown field(s) {', '.join(unknown)}; the "
                            f"block specification has: {', '.join(sorted(known))}.")
    new = {}
    for name, value in overrides.items():
        if name in NESTED:
            new[name] = _specs(name, NESTED[name], value, getattr(spec, name))
        else:
            new[name] = _value(name, getattr(spec, name), value)
    return replace(spec, **new)


def _specs(name, kind, value, current):
    """A tuple of ``kind`` from a JSON list of objects; ``current`` (the
    preset's) gives each field's kind where the spec has no default."""
    names = ", ".join(f.name for f in fields(kind))
    if not isinstance(value, list) or not value or \
            not all(isinstance(item, dict) for item in value):
        raise SettingsError(f"{name} must be a non-empty list of objects with the fields "
                            f"{names}, e.g. [{{\"name\": ...}}].")
    out = []
    for k, item in enumerate(value):
        where = f"{name}[{k}]"
        unknown = sorted(set(item) - {f.name for f in fields(kind)})
        if unknown:
            raise SettingsError(f"{where}: unknown field(s) {', '.join(unknown)}; a "
                                f"{kind.__name__} has: {names}.")
        missing = [f.name for f in fields(kind) if f.default is MISSING and f.name not in item]
        if missing:
            raise SettingsError(f"{where}: {', '.join(missing)} missing; a {kind.__name__} has: "
                                f"{names}.")
        template = current[0] if current else None
        args = {}
        for f in fields(kind):
            if f.name not in item:
                continue
            example = f.default if f.default is not MISSING else getattr(template, f.name, None)
            args[f.name] = _value(f"{where}.{f.name}", example, item[f.name])
        out.append(kind(**args))
    seen = [s.name for s in out]
    twice = sorted({n for n in seen if seen.count(n) > 1})
    if twice:
        raise SettingsError(f"{name}: the name(s) {', '.join(twice)} are given twice; the names "
                            "make the image ids and must differ.")
    return tuple(out)


def _value(where, example, value):
    """``value`` as the kind of ``example`` (float, int, str, bool or a
    tuple of them), or SettingsError naming ``where``."""
    def fail(kind):
        raise SettingsError(f"{where} must be {kind}, not {value!r}.")
    if isinstance(example, bool):
        if not isinstance(value, bool):
            fail("true or false")
        return value
    if isinstance(example, int):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not float(value).is_integer():
            fail("a whole number")
        return int(value)
    if isinstance(example, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not math.isfinite(value):
            fail("a finite number")
        return float(value)
    if isinstance(example, str):
        if not isinstance(value, str) or not value:
            fail("a non-empty string")
        return value
    if isinstance(example, tuple):
        if not isinstance(value, list) or len(value) != len(example):
            fail(f"a list of {len(example)} numbers")
        return tuple(_value(f"{where}[{k}]", e, v) for k, (e, v) in
                     enumerate(zip(example, value)))
    return value
