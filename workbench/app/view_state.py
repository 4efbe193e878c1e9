"""The shared view state: the timeline step plus every panel's display settings, as one immutable value.

GUI callbacks replace it and the render thread draws one consistent copy, so a frame never mixes half of
one change with half of another. Each panel declares the settings it owns (names and initial values);
the names share one namespace, so `state.model` is the same value for every panel that reads it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType


@dataclass(frozen=True)
class ViewState:
    """step indexes the record's steps; settings holds the panels' values, read as attributes."""

    step: int = 0
    settings: Mapping[str, object] = field(default_factory=lambda: MappingProxyType({}))

    def __getattr__(self, name: str) -> object:
        settings = self.__dict__.get("settings", {})  # only reached for names that are not fields
        if name in settings:
            return settings[name]
        raise AttributeError(f"ViewState has no setting {name!r}")

    def with_changes(self, **changes: object) -> ViewState:
        """A copy with `changes` applied; a name no panel declared is a bug in the caller, so it raises."""
        step = int(changes.pop("step", self.step))
        unknown = sorted(set(changes) - set(self.settings))
        if unknown:
            raise KeyError(
                f"ViewState: no setting {', '.join(unknown)}; a panel declares the settings it owns"
            )
        return ViewState(step, MappingProxyType({**self.settings, **changes}))

    @classmethod
    def declared(cls, owners: Iterable[tuple[str, Mapping[str, object]]]) -> ViewState:
        """The initial state from (owner, settings) pairs; two owners of one name would fight over it."""
        merged: dict[str, object] = {}
        owner_of: dict[str, str] = {}
        for owner, settings in owners:
            for name, value in settings.items():
                if name in owner_of or name in cls.__dataclass_fields__:
                    first = owner_of.get(name, "ViewState")
                    raise ValueError(f"view setting {name!r} is declared by both {first} and {owner}")
                owner_of[name] = owner
                merged[name] = value
        return cls(0, MappingProxyType(merged))
