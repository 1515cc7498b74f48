"""The line-source protocol and the in-process line queue."""

from __future__ import annotations

import numpy as np

from cell.io.links.lines import Line, LineQueue, LineSource


def _line(i: int) -> Line:
    return Line(he=np.zeros(8, np.uint16), te=np.full(8, i, np.uint16), line_index=i, encoder_count=4 * i,
                t_ns=1000 * i)


def test_queue_reads_lines_in_order_and_none_when_empty() -> None:
    q = LineQueue(capacity=4)
    source: LineSource = q
    assert source.read() is None
    for i in range(3):
        assert q.push(_line(i))
    got = [source.read() for _ in range(4)]
    assert [ln.line_index for ln in got if ln is not None] == [0, 1, 2] and got[3] is None


def test_a_full_queue_drops_and_counts_new_lines() -> None:
    q = LineQueue(capacity=2)
    assert [q.push(_line(i)) for i in range(5)] == [True, True, False, False, False]
    assert q.dropped == 3 and len(q) == 2


def test_a_line_record_accepts_a_malformed_line_for_the_acquisition_to_flag() -> None:
    bad = Line(he=np.zeros(3, np.float32), te=np.zeros(5, np.int32), line_index=-1,  # type: ignore[arg-type]
               encoder_count=0, t_ns=0)
    assert bad.n_pixels == 5
