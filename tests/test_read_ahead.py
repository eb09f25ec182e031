"""The mapping chain reads, deskews and downsamples the next sweep in a thread of its own while
the current one registers (``build_map(read_ahead=True)``, the default): the same map as one
thread, bit for bit, and the thread's errors and early ends handled as a plain loop would."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from offroad_data.errors import OffroadDataError
from offroad_data.mapping.chain import ahead, build_map
from offroad_data.mapping.mapconfig import MapConfig

POOLS = ("zmax", "zmin", "zsum", "zsq", "count", "first", "pass_count", "pass_min")


def test_items_come_in_order_and_an_error_where_its_item_would_have():
    def items():
        yield from range(5)
        raise OffroadDataError("bag.bag: message 5 is broken")

    got = []
    with pytest.raises(OffroadDataError, match="message 5"):
        for x in ahead(items(), depth=2):
            got.append(x)
    assert got == [0, 1, 2, 3, 4]


def test_a_consumer_that_stops_early_stops_the_thread_and_closes_the_items():
    closed = threading.Event()

    def items():
        try:
            yield from range(10_000)
        finally:
            closed.set()

    before = threading.active_count()
    for x in ahead(items(), depth=2):
        if x == 3:
            break
    assert closed.wait(5.0)
    assert threading.active_count() == before  # the thread has ended

    class Boom(Exception):
        pass

    closed.clear()
    with pytest.raises(Boom):  # an error of the consumer's own
        for x in ahead(items(), depth=2):
            if x == 2:
                raise Boom
    assert closed.wait(5.0)
    assert threading.active_count() == before


def test_the_map_with_and_without_read_ahead_is_the_same(map_drive):
    """Poses, fitness, every pool of the height map, the chunks and the report: equal."""
    runs = [build_map([map_drive.bag], MapConfig(), read_ahead=on) for on in (True, False)]
    a, b = runs
    assert len(a.records) == len(b.records) > 100
    for ra, rb in zip(a.records, b.records, strict=True):
        assert ra.stamp_ns == rb.stamp_ns and ra.points == rb.points
        assert np.array_equal(ra.pose, rb.pose) and np.array_equal(ra.prior, rb.prior)
        assert np.array_equal(ra.fitness, rb.fitness, equal_nan=True)
    ha, hb = a.heightmap, b.heightmap
    assert ha._slot == hb._slot
    for k in POOLS:
        assert np.array_equal(getattr(ha, "_" + k)[: ha.chunks], getattr(hb, "_" + k)[: hb.chunks])
    assert a.report.lines() == b.report.lines()
    assert set(a.timings) == set(b.timings)
