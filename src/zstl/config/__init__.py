"""Typed, frozen configuration loaded from ``params.yaml`` (``fields``).

May import nothing of zstl but ``zstl.core`` and ``zstl.schema``.
"""

from zstl.config.fields import *  # noqa: F403
