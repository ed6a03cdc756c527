"""The error of a dataset that cannot be read as written: missing, corrupt, or off its manifest."""

from __future__ import annotations

from zstl.core.errors import UserError


class DataError(UserError, RuntimeError):
    """A dataset file is missing, corrupt or does not match the schema or the manifest."""
