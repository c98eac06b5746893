"""radalign's own exception types; the CLI turns them into ``Error: ...`` and an exit code."""


class RadalignError(Exception):
    """The work failed (exit code 1)."""

    exit_code = 1


class InputError(RadalignError):
    """Bad usage or bad input: the message names the file, column or value (exit code 2)."""

    exit_code = 2


class StoreBusyError(RadalignError):
    """The database file is locked by another process for longer than we wait."""

    exit_code = 1


class Interrupted(RadalignError):
    """The user pressed Ctrl-C (exit code 130)."""

    exit_code = 130


class AsterixError(Exception):
    """An ASTERIX file cannot be read at all (message names the file).

    Raised by every layer of :mod:`pipeline.asterix`; ingest turns it into an
    :class:`InputError` naming the file.
    """
