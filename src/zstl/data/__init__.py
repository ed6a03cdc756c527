"""Datasets on disk: Parquet shards, their manifest, the verified reader, the splits and generation.

``shards`` (schema and shard files), ``manifest`` (``meta/info.json``: writer and reader),
``checks`` (content checks), ``reader`` (``load``, ``read_table``, ``verify``), ``splits``,
``generation`` and ``errors`` (``DataError``). May import ``zstl.core``, ``zstl.schema``, ``zstl.config`` and ``zstl.sim``.
"""

from zstl.data.reader import load

__all__ = ["load"]
