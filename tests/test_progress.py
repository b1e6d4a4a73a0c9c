"""cosim.progress: what a long wait shows when the output is not a terminal."""

import io

from cosim.progress import Tracker


def test_plain_lines_announce_each_part_and_count_the_unannounced():
    out = io.StringIO()                               # not a terminal: plain lines
    with Tracker(3, "build", stream=out) as t:
        t.start("the FMI binary")
        t.start("the kernel library")                 # starting the next part ends the one before
        t.advance()
        t.start("the SSP")
    assert t.done == 3
    assert out.getvalue().splitlines() == ["  build [1/3]: the FMI binary", "  build [2/3]: the kernel library",
                                           "  build [3/3]: the SSP"]
    out = io.StringIO()
    with Tracker(2, "runs", stream=out) as t:
        t.advance()
        t.advance("dask")
    assert out.getvalue().splitlines() == ["  runs: 1/2 done", "  runs: 2/2 done (dask)"]


def test_a_disabled_tracker_prints_nothing_and_still_counts():
    out = io.StringIO()
    with Tracker(2, "runs", stream=out, enabled=False) as t:
        t.start("a")
        t.advance()
    assert out.getvalue() == "" and t.done == 1
