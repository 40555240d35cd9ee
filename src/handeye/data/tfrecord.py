"""TFRecord files without TensorFlow: the framing, with both CRCs verified.

A TFRecord file is a sequence of records, each (little-endian)::

    uint64 length
    uint32 masked_crc32c(length bytes)
    byte   data[length]
    uint32 masked_crc32c(data)

with ``masked(crc) = ((crc >> 15) | (crc << 17)) + 0xA282EAD8  (mod 2**32)``. The CRC is
CRC-32C (Castagnoli), computed by the ``crc32c`` package (C, hardware-accelerated).
"""

from __future__ import annotations

import struct
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import crc32c

from handeye.errors import HandeyeError

OnError = Literal["raise", "skip"]

_MASK_DELTA = 0xA282EAD8
_U32 = 0xFFFFFFFF
_HEADER = struct.Struct("<QI")  # length, masked crc of the length
_FOOTER = struct.Struct("<I")  # masked crc of the data


class TFRecordError(ValueError, HandeyeError):
    """A record whose framing or CRC is wrong; the message names the file and index."""

    def __init__(self, file: str, index: int, reason: str) -> None:
        super().__init__(f"{file}: record {index}: {reason}")
        self.file, self.index, self.reason = file, index, reason


@dataclass(frozen=True)
class RawRecord:
    """One record's payload and where it came from (``index`` counts from 0 per file)."""

    file: str
    index: int
    data: bytes


@dataclass(frozen=True)
class Skipped:
    """A record left out in ``skip`` mode, and why."""

    file: str
    index: int
    reason: str

    def __str__(self) -> str:
        return f"{self.file}:{self.index}: {self.reason}"


def masked_crc(data: bytes) -> int:
    """The TFRecord masked CRC-32C of ``data``."""
    crc = crc32c.crc32c(data)
    return (((crc >> 15) | (crc << 17)) + _MASK_DELTA) & _U32


def read_tfrecord(
    path: str | Path,
    *,
    on_error: OnError = "raise",
    skipped: list[Skipped] | None = None,
) -> Iterator[RawRecord]:
    """Yield the verified records of one file.

    With ``on_error="raise"`` a bad record raises :class:`TFRecordError`. With ``"skip"``
    it is warned about and appended to ``skipped``: a bad data CRC skips that record; a
    bad length CRC or a truncated file leaves no trustworthy position to go on from, so
    the rest of the file is skipped (reported as one entry at that index).
    """
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error: expected 'raise' or 'skip', got {on_error!r}")
    name = str(path)

    def bad(index: int, reason: str) -> None:
        err = TFRecordError(name, index, reason)
        if on_error == "raise":
            raise err
        warnings.warn(f"skipping {err}", stacklevel=3)
        if skipped is not None:
            skipped.append(Skipped(name, index, reason))

    with open(path, "rb") as f:
        index = 0
        while True:
            header = f.read(_HEADER.size)
            if not header:
                return
            if len(header) < _HEADER.size:
                bad(index, f"truncated header ({len(header)} of {_HEADER.size} bytes)")
                return
            length, length_crc = _HEADER.unpack(header)
            if masked_crc(header[:8]) != length_crc:
                bad(index, "length CRC mismatch (corrupt file; rest of the file unreadable)")
                return
            data = f.read(length)
            footer = f.read(_FOOTER.size)
            if len(data) < length or len(footer) < _FOOTER.size:
                bad(index, f"truncated record (expected {length} data bytes and a CRC)")
                return
            if masked_crc(data) != _FOOTER.unpack(footer)[0]:
                bad(index, "data CRC mismatch (corrupt record)")
            else:
                yield RawRecord(name, index, data)
            index += 1


def write_tfrecord(path: str | Path, payloads: Iterable[bytes]) -> None:
    """Write ``payloads`` as one TFRecord file (the framing :func:`read_tfrecord` reads)."""
    with open(path, "wb") as f:
        for data in payloads:
            length = struct.pack("<Q", len(data))
            f.write(length + struct.pack("<I", masked_crc(length)))
            f.write(data + _FOOTER.pack(masked_crc(data)))
