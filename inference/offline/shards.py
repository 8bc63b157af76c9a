"""Which trigger indices a run covers: fixed chunks, and shards made of whole chunks.

A session's trigger indices ``first..last`` are cut into chunks at absolute multiples of
``chunk_size`` (chunk ``[c * size, (c + 1) * size)``, clipped to the session's range), so
that the chunks of a shard are the chunks of the unsharded run. Tracking restarts at every
chunk (the first index of a chunk is located afresh), which makes each chunk's poses a
function of that chunk's frames alone: N shards merged equal one unsharded run, and a
resumed run equals an uninterrupted one. Shard ``I/N`` (1-based, as SLURM array task ids
usually are) is the I-th of N contiguous runs of chunks, as even as whole chunks allow.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

DEFAULT_CHUNK_SIZE = 256
_SHARD = re.compile(r"^\s*(\d+)\s*/\s*(\d+)\s*$")


@dataclass(frozen=True)
class Shard:
    """Shard ``index`` (1-based) of ``count``."""

    index: int
    count: int

    def __post_init__(self) -> None:
        if self.count < 1 or not 1 <= self.index <= self.count:
            raise ValueError(f"shard must be I/N with 1 <= I <= N, got {self.index}/{self.count}")

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"


WHOLE = Shard(1, 1)


def parse_shard(text: str) -> Shard:
    """``"I/N"`` -> Shard; ValueError naming the text otherwise."""
    match = _SHARD.match(str(text))
    if match is None:
        raise ValueError(f"shard must be I/N with 1 <= I <= N (for example 2/8), got {text!r}")
    index, count = int(match.group(1)), int(match.group(2))
    if count < 1 or not 1 <= index <= count:
        raise ValueError(f"shard must be I/N with 1 <= I <= N (for example 2/8), got {text!r}")
    return Shard(index, count)


def check_chunk_size(chunk_size: int) -> int:
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"chunk size must be an integer >= 1, got {chunk_size!r}")
    return chunk_size


def chunks_of(first: int, last: int, chunk_size: int) -> list[tuple[int, int]]:
    """The chunks ``[(start, stop), ...]`` (stop exclusive) covering ``first..last``."""
    check_chunk_size(chunk_size)
    if last < first:
        return []
    starts = range((first // chunk_size) * chunk_size, last + 1, chunk_size)
    return [(max(s, first), min(s + chunk_size, last + 1)) for s in starts]


def shard_chunks(chunks: list[tuple[int, int]], shard: Shard) -> list[tuple[int, int]]:
    """The contiguous run of ``chunks`` that is ``shard``'s (possibly none: more shards than chunks)."""
    bounds = np.linspace(0, len(chunks), shard.count + 1)
    lo, hi = int(np.floor(bounds[shard.index - 1])), int(np.floor(bounds[shard.index]))
    return chunks[lo:hi]
