"""Errors the library raises for bad input. The CLI prints them as one line and exits non-zero."""


class GaudpError(Exception):
    """Base for user-facing errors: the message names the input and what was expected."""


class BadInputError(GaudpError, ValueError):
    """An argument, flag or file does not have the expected shape, type or range."""


class CorruptArtifactError(GaudpError):
    """A checkpoint, store or recording failed its structure or checksum check."""


class MismatchError(GaudpError):
    """An artefact was made for another task, arm count, image size or model kind."""
