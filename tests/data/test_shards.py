"""Shards are written with page checksums, so a flipped bit fails the Parquet reader."""

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from zstl.data.shards import shard_files


def test_shards_are_written_with_page_checksums(tiny_dataset):
    meta = pq.ParquetFile(shard_files(tiny_dataset["generated"] / "main")[0]).metadata
    assert meta.num_row_groups == 1
    with pytest.raises(OSError, match="CRC"):  # a flipped bit inside a data page fails the page CRC
        data = bytearray(shard_files(tiny_dataset["generated"] / "main")[0].read_bytes())
        data[len(data) // 2] ^= 1
        pq.ParquetFile(pa.BufferReader(bytes(data)), page_checksum_verification=True).read()
