"""The live service's garbage collection between epochs (EpochCollector)."""

from __future__ import annotations

import gc
import weakref

from dockpose.stream.wmps_live import EpochCollector


class _Node:
    pass


def test_the_collector_runs_between_epochs_what_the_thresholds_would_run():
    saved = gc.get_threshold()
    col = EpochCollector()
    col.start()
    try:
        assert gc.get_threshold() == EpochCollector.BACKSTOP
        assert gc.get_freeze_count() > 0  # the warm-up's objects: never scanned again
        col.after_epoch()  # nothing allocated yet: no collection
        a, b = _Node(), _Node()
        a.other, b.other = b, a  # a cycle: only the cyclic collector frees it
        probe = weakref.ref(a)
        del a, b
        keep = [[] for _ in range(saved[0] + 10)]  # more than the default gen-0 threshold
        assert probe() is not None  # the backstop let the count pass the default
        col.after_epoch()
        assert probe() is None and gc.get_count()[0] < saved[0]
        del keep
    finally:
        col.stop()
    assert gc.get_threshold() == saved and gc.get_freeze_count() == 0


def test_services_in_one_process_share_the_collector_until_the_last_stops():
    saved = gc.get_threshold()
    first, second = EpochCollector(), EpochCollector()
    first.start()
    second.start()
    first.stop()
    assert gc.get_threshold() == EpochCollector.BACKSTOP  # the second still runs
    second.stop()
    second.stop()  # twice: no effect
    assert gc.get_threshold() == saved and gc.get_freeze_count() == 0
