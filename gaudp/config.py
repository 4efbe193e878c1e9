"""Typed dataclass configs: presets by name, JSON round trip, validation in __post_init__.

Each room defines its own config dataclass next to its code and registers presets with
`register_presets`; this module holds only the shared machinery so rooms do not collide.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import types
import typing
from typing import Any, TypeVar

from gaudp.errors import BadInputError

PRESET_NAMES = ("tiny", "cpu", "paper")

C = TypeVar("C")
_PRESETS: dict[type, dict[str, Any]] = {}


def register_presets(cls: type[C], presets: dict[str, C]) -> None:
    """Register named instances (or zero-arg factories) of a config class."""
    _PRESETS[cls] = dict(presets)


def preset(cls: type[C], name: str) -> C:
    """The named preset of `cls`; an unknown name raises a one-line error listing the valid ones."""
    table = _PRESETS.get(cls, {})
    if name not in table:
        raise BadInputError(
            f"unknown preset {name!r} for {cls.__name__}; valid: {', '.join(table)}", field="preset"
        )
    value = table[name]
    value = value() if callable(value) and not dataclasses.is_dataclass(value) else value
    return dataclasses.replace(value)


def preset_names(cls: type) -> list[str]:
    return list(_PRESETS.get(cls, {}))


def renamed_fields(**old_to_new: str):
    """Class decorator: `old=new` pairs of field spellings that saved run configs and checkpoint metadata use
    (and callers may pass). The old names are accepted as constructor keywords (so in `dataclasses.replace`
    too) and as keys of a saved dict (`from_dict`); `to_dict` writes only the new names.

    An old name given together with its new one wins: `dataclasses.replace(cfg, old=v)` passes every
    current field, the new name's current value included, alongside the caller's change.
    """

    def decorate(cls: type[C]) -> type[C]:
        init = cls.__init__

        @functools.wraps(init)
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            init(self, *args, **_renamed_keys(cls, kwargs))

        cls.__init__ = __init__
        _RENAMED[cls] = dict(old_to_new)
        return cls

    return decorate


_RENAMED: dict[type, dict[str, str]] = {}


def _renamed_keys(cls: type, data: dict[str, Any]) -> dict[str, Any]:
    """`data` with `cls`'s old field names replaced by the new ones (the old value wins a clash)."""
    renames = _RENAMED.get(cls, {})
    if not renames.keys() & data.keys():
        return data
    out = {k: v for k, v in data.items() if k not in renames}
    out.update({new: data[old] for old, new in renames.items() if old in data})
    return out


def to_dict(cfg: Any) -> Any:
    if dataclasses.is_dataclass(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (list, tuple)):
        return [to_dict(v) for v in cfg]
    if isinstance(cfg, dict):
        return {k: to_dict(v) for k, v in cfg.items()}
    return cfg


def from_dict(cls: type[C], data: dict[str, Any]) -> C:
    """Rebuild a (nested) dataclass from `to_dict` output; unknown keys are an error."""
    if not isinstance(data, dict):
        raise BadInputError(f"{cls.__name__}: expected a JSON object, got {type(data).__name__}")
    data = _renamed_keys(cls, data)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise BadInputError(f"{cls.__name__}: unknown config keys {sorted(unknown)}")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        kwargs[f.name] = _coerce(hints.get(f.name, Any), data[f.name])
    return cls(**kwargs)


def _coerce(tp: Any, value: Any) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(value, dict):
        return from_dict(tp, value)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            if arg is type(None) and value is None:
                return None
            if dataclasses.is_dataclass(arg) and isinstance(value, dict):
                return from_dict(arg, value)
        return value
    if origin is tuple and isinstance(value, list):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v) for v in value)
        return tuple(_coerce(a, v) for a, v in zip(args, value, strict=False))
    if origin is list and isinstance(value, list):
        (arg,) = typing.get_args(tp) or (Any,)
        return [_coerce(arg, v) for v in value]
    return value


def to_json(cfg: Any) -> str:
    return json.dumps(to_dict(cfg), indent=2, sort_keys=True)
