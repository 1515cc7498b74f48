"""Recorded detector lines: `cell record` writes them, the vision worker replays them for regression runs.

File layout: ``CELLLINES`` magic (9 bytes), version u8, pixels u32, metadata length u32, the metadata as
JSON (what was recorded: the config's detector settings, the twin's seed, the scene's truth when there is
one), then one record per line: line index i64, encoder count i64, t_ns i64, HE uint16[pixels],
TE uint16[pixels], little-endian. A file cut short by a crash is read up to its last whole record.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any, BinaryIO, Self

import numpy as np

from cell.io.links.lines import Line

MAGIC = b"CELLLINES"
VERSION = 1
_HEAD = struct.Struct("<BII")
_META = struct.Struct("<qqq")


class LineFileError(ValueError):
    """Not a line file of this version."""


class LineFileWriter:
    """Appends lines to a new file."""

    def __init__(self, path: str | Path, pixels: int, metadata: dict[str, Any] | None = None) -> None:
        self.path = Path(path)
        self.pixels = pixels
        meta = json.dumps(metadata or {}).encode()
        self._fh: BinaryIO = self.path.open("wb")
        self._fh.write(MAGIC + _HEAD.pack(VERSION, pixels, len(meta)) + meta)
        self.lines = 0

    def write(self, line: Line) -> None:
        """Append ``line`` (ValueError if its arrays are not ``pixels`` long)."""
        if line.he.shape != (self.pixels,) or line.te.shape != (self.pixels,):
            raise ValueError(f"a line of {line.he.shape}/{line.te.shape} pixels in a {self.pixels}-pixel file")
        self._fh.write(_META.pack(line.line_index, line.encoder_count, line.t_ns)
                       + line.he.astype("<u2", copy=False).tobytes() + line.te.astype("<u2", copy=False).tobytes())
        self.lines += 1

    def close(self) -> None:
        """Flush and close."""
        self._fh.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LineFileReader:
    """A recorded file as a :class:`cell.io.links.lines.LineSource`: one line per :meth:`read`, None at the end."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._fh: BinaryIO = self.path.open("rb")
        try:
            self.pixels, self.metadata = self._header()
        except BaseException:
            self._fh.close()  # a refused file is not left open
            raise
        self._record = _META.size + 4 * self.pixels
        self.truncated = False

    def _header(self) -> tuple[int, dict[str, Any]]:
        magic = self._fh.read(len(MAGIC))
        if magic != MAGIC:
            raise LineFileError(f"{self.path} is not a recorded line file")
        head = self._fh.read(_HEAD.size)
        if len(head) < _HEAD.size:
            raise LineFileError(f"{self.path} ends inside its header")
        version, pixels, n_meta = _HEAD.unpack(head)
        if version != VERSION:
            raise LineFileError(f"{self.path} is version {version}; this code reads version {VERSION}")
        try:
            metadata: dict[str, Any] = json.loads(self._fh.read(n_meta) or b"{}")
        except ValueError as exc:
            raise LineFileError(f"{self.path} has a corrupt header: {exc}") from None
        return int(pixels), metadata

    def read(self) -> Line | None:
        """The next line, or None at the end of the file (or of its last whole record)."""
        raw = self._fh.read(self._record)
        if len(raw) < self._record:
            self.truncated = len(raw) > 0
            return None
        index, count, t_ns = _META.unpack_from(raw, 0)
        p = self.pixels
        he = np.frombuffer(raw, dtype="<u2", count=p, offset=_META.size).astype(np.uint16)
        te = np.frombuffer(raw, dtype="<u2", count=p, offset=_META.size + 2 * p).astype(np.uint16)
        return Line(he=he, te=te, line_index=int(index), encoder_count=int(count), t_ns=int(t_ns))

    def close(self) -> None:
        """Close the file."""
        self._fh.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
