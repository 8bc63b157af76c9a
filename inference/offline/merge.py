"""``oms infer merge``: the outputs of shards 1..N of one run joined into the run's output."""

from __future__ import annotations

import pathlib
from collections.abc import Sequence

from inference.offline.poses import PoseTable, concatenate, load_npz
from inference.offline.shards import parse_shard

SHARD_KEYS = ("shard", "shard_first_index", "shard_last_index")


class MergeError(ValueError):
    """Shard files that are not the N shards of one run; names the file and the key."""


def merge_shards(paths: Sequence[pathlib.Path]) -> PoseTable:
    """Every shard of one run (any order) -> the table an unsharded run gives."""
    if not paths:
        raise MergeError("merge needs the shard files of one run, got none")
    tables = [load_npz(p) for p in paths]
    shards: dict[int, pathlib.Path] = {}
    count = None
    reference = {k: v for k, v in tables[0].info.items() if k not in SHARD_KEYS}
    for path, table in zip(paths, tables, strict=True):
        if "shard" not in table.info:
            raise MergeError(
                f"{path}: not the output of an oms infer shard (no 'shard' in its info)"
            )
        shard = parse_shard(table.info["shard"])
        rest = {k: v for k, v in table.info.items() if k not in SHARD_KEYS}
        differ = sorted(k for k in set(rest) | set(reference) if rest.get(k) != reference.get(k))
        if differ:
            raise MergeError(
                f"{path}: of another run than {paths[0]} (differs in {', '.join(differ)})"
            )
        if count is not None and shard.count != count:
            raise MergeError(f"{path}: shard {shard} is not one of {count} like {paths[0]}")
        if shard.index in shards:
            raise MergeError(f"{path}: shard {shard} is also {shards[shard.index]}")
        shards[shard.index] = path
        count = shard.count
    missing = [str(i) for i in range(1, count + 1) if i not in shards]
    if missing:
        raise MergeError(
            f"shards {', '.join(f'{i}/{count}' for i in missing)} are missing (got {len(paths)} of {count})"
        )
    info = {**reference, "shard": "1/1", "shard_first_index": reference["session_first_index"],
            "shard_last_index": reference["session_last_index"]}  # fmt: skip
    return concatenate(tables, info)
