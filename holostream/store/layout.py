"""Chunk layout of a store's derived (Z, Y, ...) arrays: one plane per chunk, or one
plane per shard in chunks of a few rows (docs/scaling.md)."""

from __future__ import annotations

from typing import Any


def chunk_layout(shape: tuple[int, ...], shard_rows: int | None) -> dict[str, Any]:
    """Chunking of a derived (Z, Y, ...) array: one plane per chunk, or with
    ``shard_rows`` one plane per shard in chunks of that many rows (the shard rounded up
    to whole chunks; zarr clips the last at the array's edge)."""
    plane = (1, *shape[1:])
    if shard_rows is None or shard_rows >= shape[1]:
        return {"chunks": plane}
    rows = -(-shape[1] // shard_rows) * shard_rows
    return {"chunks": (1, shard_rows, *shape[2:]), "shards": (1, rows, *shape[2:])}
