"""Detector lines through shared memory and through recorded files."""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np
import pytest

from cell.io.links.linefile import LineFileError, LineFileReader, LineFileWriter
from cell.io.links.linering import LineRingError, LineRingReader, LineRingWriter
from cell.io.links.lines import Line

PIX = 64


def _line(i: int) -> Line:
    rng = np.random.default_rng(i)
    return Line(he=rng.integers(0, 60000, PIX, dtype=np.uint16), te=rng.integers(0, 60000, PIX, dtype=np.uint16),
                line_index=i, encoder_count=4 * (i + 1), t_ns=1000 * i)


def _same(a: Line, b: Line) -> bool:
    return (np.array_equal(a.he, b.he) and np.array_equal(a.te, b.te) and a.line_index == b.line_index
            and a.encoder_count == b.encoder_count and a.t_ns == b.t_ns)


def _name() -> str:
    return f"cell-lines-{uuid.uuid4().hex[:10]}"


def test_lines_pass_through_the_ring_intact_and_in_order() -> None:
    name = _name()
    with LineRingWriter.create(name, PIX, 32) as w, LineRingReader.attach(name) as r:
        assert r.read() is None
        for i in range(100):
            assert w.write(_line(i))
            got = r.read()
            assert got is not None and _same(got, _line(i))
        assert r.read() is None and r.lost == 0


def test_a_reader_that_falls_behind_loses_the_oldest_lines_and_counts_them() -> None:
    name = _name()
    with LineRingWriter.create(name, PIX, 16) as w, LineRingReader.attach(name) as r:
        for i in range(40):
            w.write(_line(i))
        got = [r.read() for _ in range(16)]
        assert [g.line_index for g in got if g is not None] == list(range(24, 40))
        assert r.lost == 24


def test_a_line_of_the_wrong_size_is_not_written() -> None:
    name = _name()
    with LineRingWriter.create(name, PIX, 8) as w:
        bad = Line(np.zeros(PIX + 1, np.uint16), np.zeros(PIX + 1, np.uint16), 0, 0, 0)
        assert not w.write(bad)
        assert w.head == 0


def test_a_restarted_reader_resumes_at_the_stored_checkpoint() -> None:
    name = _name()
    with LineRingWriter.create(name, PIX, 64) as w:
        r = LineRingReader.attach(name)
        for i in range(50):
            w.write(_line(i))
        for _ in range(30):
            r.read()
        r.checkpoint(12)
        r.close()  # the worker died
        again = LineRingReader.attach(name)
        cp = again.stored_checkpoint()
        assert cp == 12
        assert again.seek(cp) == 12
        got = again.read()
        assert got is not None and got.line_index == 12
        again.close()


def test_seek_to_a_line_the_ring_no_longer_holds_starts_at_the_oldest() -> None:
    name = _name()
    with LineRingWriter.create(name, PIX, 16) as w, LineRingReader.attach(name) as r:
        assert r.seek(0) == -1
        for i in range(100):
            w.write(_line(i))
        assert r.seek(3) == 84
        assert r.seek(1000) == 99


def test_a_segment_that_is_not_a_line_ring_is_refused() -> None:
    from multiprocessing import shared_memory

    name = _name()
    shm = shared_memory.SharedMemory(name=name, create=True, size=4096)
    try:
        with pytest.raises(LineRingError):
            LineRingReader.attach(name)
    finally:
        shm.close()
        shm.unlink()


def test_a_recorded_file_replays_every_line_and_its_metadata(tmp_path: Path) -> None:
    path = tmp_path / "rec.lines"
    with LineFileWriter(path, PIX, {"seed": 5, "truth": [{"device_id": 1}]}) as w:
        for i in range(20):
            w.write(_line(i))
    with LineFileReader(path) as r:
        assert r.metadata == {"seed": 5, "truth": [{"device_id": 1}]}
        got = [r.read() for _ in range(21)]
    assert got[-1] is None
    assert all(g is not None and _same(g, _line(i)) for i, g in enumerate(got[:-1]))


def test_a_file_cut_short_by_a_crash_is_read_to_its_last_whole_line(tmp_path: Path) -> None:
    path = tmp_path / "rec.lines"
    with LineFileWriter(path, PIX) as w:
        for i in range(5):
            w.write(_line(i))
    data = path.read_bytes()
    path.write_bytes(data[:-10])
    with LineFileReader(path) as r:
        n = 0
        while r.read() is not None:
            n += 1
        assert n == 4 and r.truncated


def test_a_file_that_is_not_a_recording_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "x.lines"
    path.write_bytes(b"hello world, not lines")
    with pytest.raises(LineFileError):
        LineFileReader(path)
