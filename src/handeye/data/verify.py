"""``handeye data verify``: read every row group of every shard and decode every image,
naming each bad shard and row.

``data info`` reads only the light columns, so a shard damaged inside its image pages
passes it; training or ``data show`` would then fail on that attempt. This check reads
what they read, once, and lists every fault instead of stopping at the first.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa

from handeye.data.shards import (
    COLUMNS,
    DatasetError,
    decode_depth,
    decode_rgb,
    list_shards,
    open_shard,
    present_columns,
    row_to_record,
)


@dataclass(frozen=True)
class Fault:
    """One thing wrong: ``row`` (within the shard) is None when the whole shard, or a
    whole row group, cannot be read."""

    shard: str
    row: int | None
    group: int | None
    error: str


@dataclass
class VerifyReport:
    """What :func:`verify_dataset` found. ``attempts``: rows read and decoded intact."""

    path: str
    shards: int = 0
    rows: int = 0
    attempts: int = 0
    images: int = 0
    faults: list[Fault] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.faults

    @property
    def bad_shards(self) -> list[str]:
        return sorted({f.shard for f in self.faults})

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "ok": self.ok,
            "shards": self.shards,
            "rows": self.rows,
            "attempts": self.attempts,
            "images": self.images,
            "bad_shards": self.bad_shards,
            "faults": [asdict(f) for f in self.faults],
        }

    def summary(self) -> str:
        head = (
            f"{self.path}: {self.shards} shards, {self.attempts} attempts and {self.images} "
            "images (RGB and depth) read intact"
        )
        if self.ok:
            return head
        lines = [f"{head}; {len(self.faults)} faults in {len(self.bad_shards)} shards:"]
        for f in self.faults:
            where = "" if f.row is None else f" row {f.row}"
            where += "" if f.group is None else f" (row group {f.group})"
            lines.append(f"  {f.shard}{where}: {f.error}")
        return "\n".join(lines)


def _message(error: BaseException) -> str:
    return " ".join(str(error).split()) or type(error).__name__


def verify_dataset(root: str | Path) -> VerifyReport:
    """Read every shard of ``root`` (a dataset directory or one shard) row group by row
    group, decode every RGB and depth PNG and rebuild each record."""
    report = VerifyReport(str(root))
    shards = list_shards(root)
    if not shards:
        raise DatasetError(f"{root}: no shards (*.parquet) to verify")
    for path in shards:
        report.shards += 1
        try:
            f = open_shard(path)
        except DatasetError as e:
            report.faults.append(Fault(str(path), None, None, _message(e)))
            continue
        cols = present_columns(f, COLUMNS)
        row = 0
        for g in range(f.num_row_groups):
            size = f.metadata.row_group(g).num_rows
            try:
                rows = f.read_row_group(g, columns=cols).to_pylist()
            except (pa.ArrowException, OSError, ValueError) as e:
                for k in range(size):
                    report.faults.append(Fault(str(path), row + k, g, f"unreadable: {_message(e)}"))
                row += size
                continue
            for data in rows:
                report.rows += 1
                try:
                    for k, png in enumerate(data["images"]):
                        _decode(decode_rgb, png, "images", k)
                    for k, png in enumerate(data["depths"]):
                        _decode(decode_depth, png, "depths", k)
                    row_to_record(data)
                except Exception as e:  # any fault of a row is reported, not raised
                    report.faults.append(Fault(str(path), row, g, _message(e)))
                else:
                    report.attempts += 1
                    report.images += len(data["images"]) + len(data["depths"])
                row += 1
    return report


def _decode(decode: Any, png: bytes, column: str, k: int) -> None:
    try:
        decode(png)
    except Exception as e:
        raise ValueError(f"{column}[{k}]: not a decodable PNG: {_message(e)}") from e
