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
            init(self, *args, **current_names(cls, kwargs))

        cls.__init__ = __init__
        _RENAMED[cls] = dict(old_to_new)
        return cls

    return decorate


_RENAMED: dict[type, dict[str, str]] = {}


def current_names(cls: type, data: dict[str, Any]) -> dict[str, Any]:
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
    data = current_names(cls, data)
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


def parse_override(text: str) -> tuple[str, Any]:
    """'unet.down_dims=[96,128,256]' -> ('unet.down_dims', [96, 128, 256]). The value is read as JSON
    (numbers, lists, true/false, null, quoted strings); anything JSON does not read stays a string, so
    `diffusion.sampler=ddim` needs no quotes."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise BadInputError(f"{text!r}: expected KEY=VALUE, e.g. fusion_hidden=64", field="set")
    try:
        return key, json.loads(raw)
    except json.JSONDecodeError:
        return key, raw.strip()


def parse_overrides(texts: list[str]) -> dict[str, Any]:
    """Several KEY=VALUE texts -> {key: value}; a key given twice is refused (which one was meant?)."""
    out: dict[str, Any] = {}
    for text in texts:
        key, value = parse_override(text)
        if key in out:
            raise BadInputError(f"{key!r} is given twice ({out[key]!r} and {value!r})", field="set")
        out[key] = value
    return out


def with_overrides(cfg: C, overrides: dict[str, Any], *, frozen: tuple[str, ...] = (), prefix: str = "") -> C:
    """`cfg` with dotted-path fields replaced ({'unet.down_dims': [96, 128, 256], 'fusion_hidden': 64}),
    every touched dataclass rebuilt so its own `__post_init__` validates the result.

    A key names a field by its path from `cfg`; an unknown one is refused with the valid names at that
    level, a value of the wrong kind with the kind the field holds. `frozen` lists top-level fields that
    callers set some other way (a flag, the store) and may not be overridden here. `prefix` is how the user
    spells the path to `cfg` ('train.'), for the messages.
    """
    for key, value in overrides.items():
        shown = prefix + key
        if key.split(".", 1)[0] in frozen:
            raise BadInputError(
                f"{shown!r} is not settable here; it comes from its own flag or the data", field="set"
            )
        try:
            cfg = _replace_path(cfg, key.split("."), value, shown, prefix)
        except BadInputError as e:
            if e.field == "set":
                raise
            raise BadInputError(f"{shown}={value!r} is refused: {e}", field="set") from e
        except (TypeError, ValueError) as e:  # a __post_init__ that converts before it checks
            raise BadInputError(f"{shown}={value!r} is refused: {e}", field="set") from e
    return cfg


def _replace_path(cfg: Any, path: list[str], value: Any, key: str, at: str) -> Any:
    """`cfg` with the field at `path` set to `value`; `key` is the whole path as typed, `at` the part of
    it that leads to `cfg`."""
    names = [f.name for f in dataclasses.fields(cfg)]
    name = path[0]
    if name not in names:
        raise BadInputError(
            f"{key!r}: {type(cfg).__name__} has no field {name!r}; valid: {', '.join(at + n for n in names)}",
            field="set",
        )
    current = getattr(cfg, name)
    if len(path) > 1:
        if not dataclasses.is_dataclass(current):
            raise BadInputError(f"{key!r}: {at + name!r} is a value, not a group of fields", field="set")
        inner = _replace_path(current, path[1:], value, key, f"{at}{name}.")
        return dataclasses.replace(cfg, **{name: inner})
    if dataclasses.is_dataclass(current):
        inner = ", ".join(f"{at}{name}.{f.name}" for f in dataclasses.fields(current))
        raise BadInputError(f"{key!r} is a group of fields; set one of {inner}", field="set")
    hint = typing.get_type_hints(type(cfg)).get(name, Any)
    return dataclasses.replace(cfg, **{name: _typed(hint, value, current, key)})


def _typed(hint: Any, value: Any, current: Any, key: str) -> Any:
    """`value` (from JSON, where a list stands for a tuple) as the field's type hint says, if it is of that
    kind: an int passes for a float; a tuple needs its length and each element's kind. Anything else is a
    one-line error. Fields typed loosely (Any, unions, dicts) take what they are given and leave the
    checking to `__post_init__`."""
    base = typing.get_origin(hint) or hint
    ok = False
    if base is tuple and isinstance(value, (list, tuple)):
        args = typing.get_args(hint)
        each = [args[0]] * len(value) if len(args) == 2 and args[1] is Ellipsis else list(args)
        if not args:
            return tuple(value)
        if len(each) == len(value):
            return tuple(_typed(t, v, current, key) for t, v in zip(each, value, strict=True))
    elif base in (bool, str):
        ok = isinstance(value, base)
    elif base is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif base is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif base is not tuple:
        return _coerce(hint, value)
    if ok:
        return value
    raise BadInputError(f"{key!r}: expected {_kind(hint)} (now {current!r}), got {value!r}", field="set")


def _kind(hint: Any) -> str:
    """'int', 'tuple of 2 float', 'tuple of int': how a type hint reads in a message."""
    base = typing.get_origin(hint) or hint
    if base is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"tuple of {_kind(args[0])}"
        return f"tuple of {len(args)} {', '.join(sorted({_kind(a) for a in args}))}" if args else "tuple"
    return getattr(base, "__name__", str(base))
