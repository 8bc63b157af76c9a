"""Chunks and shards of ``oms infer``: every trigger index exactly once, on chunk boundaries."""

from __future__ import annotations

import pytest

from inference.offline import Shard, chunks_of, parse_shard, shard_chunks


@pytest.mark.parametrize(
    ("first", "last", "size"), [(0, 0, 1), (0, 999, 256), (300, 1300, 256), (5, 9, 100)]
)
@pytest.mark.parametrize("count", [1, 2, 3, 7, 50])
def test_shards_cover_every_index_once_in_order_on_the_unsharded_chunks(
    first, last, size, count
) -> None:
    chunks = chunks_of(first, last, size)
    assert chunks[0][0] == first and chunks[-1][1] == last + 1
    assert all(start % size == 0 for start, _ in chunks[1:])  # absolute boundaries
    joined = [c for i in range(1, count + 1) for c in shard_chunks(chunks, Shard(i, count))]
    assert joined == chunks
    sizes = [len(shard_chunks(chunks, Shard(i, count))) for i in range(1, count + 1)]
    assert max(sizes) - min(sizes) <= 1


def test_an_empty_range_has_no_chunks() -> None:
    assert chunks_of(10, 9, 4) == []
    assert shard_chunks([], Shard(2, 3)) == []


@pytest.mark.parametrize(
    ("text", "shard"), [("1/1", Shard(1, 1)), ("3/8", Shard(3, 8)), (" 8 / 8 ", Shard(8, 8))]
)
def test_parse_shard(text, shard) -> None:
    assert parse_shard(text) == shard
    assert str(shard) == f"{shard.index}/{shard.count}"


@pytest.mark.parametrize("text", ["3/2", "0/0", "0/1", "1/0", "-1/2", "1/2/3", "", "a/b"])
def test_bad_shards(text) -> None:
    with pytest.raises(
        ValueError, match=rf"^shard must be I/N with 1 <= I <= N \(for example 2/8\), got {text!r}$"
    ):
        parse_shard(text)


def test_bad_chunk_size() -> None:
    with pytest.raises(ValueError, match=r"^chunk size must be an integer >= 1, got 0$"):
        chunks_of(0, 10, 0)
