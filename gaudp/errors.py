"""Errors the library raises for bad input. The CLI prints them as one line and exits non-zero.

An error about one input names it by its library name in `field` (a config field or argument, e.g.
"seed_start"), not by a command-line flag: the library is also called from Python, where no flag exists.
The CLI turns the field into the flag the user typed (`workbench.errors.flag_for`), in one place.
"""

from __future__ import annotations


class GaudpError(Exception):
    """Base for user-facing errors: the message names the input and what was expected.

    `str(err)` is "field: detail" when a field is given, else the detail alone. The CLI prints it after
    `label` and exits with `exit_code`.
    """

    label = "error"
    exit_code = 2

    def __init__(self, detail: str, *, field: str | None = None):
        super().__init__(detail)
        self.detail = detail
        self.field = field

    def __str__(self) -> str:
        return f"{self.field}: {self.detail}" if self.field else self.detail

    def __reduce__(self):  # keep `field` across process boundaries (eval/collect workers)
        return _rebuild, (type(self), self.detail, self.field)


def _rebuild(cls: type[GaudpError], detail: str, field: str | None) -> GaudpError:
    return cls(detail, field=field)


class BadInputError(GaudpError, ValueError):
    """An argument, flag or file does not have the expected shape, type or range."""


class CorruptArtifactError(GaudpError):
    """A checkpoint, store or recording failed its structure or checksum check."""


class MismatchError(GaudpError):
    """An artefact was made for another task, arm count, image size or model kind."""
