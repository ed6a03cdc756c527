"""Errors caused by the user's input (params, data files, scene files, instructions).

The CLI reports a ``UserError`` as one ``error:`` line and exit status 2.
"""


class UserError(Exception):
    """Bad input: the message names the problem and how to fix it."""


class CheckpointError(UserError, RuntimeError):
    """A checkpoint is missing, unreadable, altered or of the wrong kind."""


class OutputError(UserError):
    """An output can't be written (a full disk, no permission); what was there is unchanged."""
