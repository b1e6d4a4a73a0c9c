"""experiments.progress: what a long wait shows when the output is not a terminal."""

import io

from experiments.progress import Tracker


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


def test_outcomes_are_counted_and_plain_lines_come_at_most_every_so_often(monkeypatch):
    """With ``every``, a line at the first part done here (the first ETA), then only when
    ``every`` seconds have passed since the last one, and at the end; each with the counts
    by outcome and, before the end, the ETA from the mean rate of the parts done here (a
    resumed job's earlier parts excluded)."""
    import experiments.progress as progress
    clock = [100.0]
    monkeypatch.setattr(progress.time, "monotonic", lambda: clock[0])
    out = io.StringIO()
    with Tracker(6, "runs", stream=out, every=10.0, outcomes=("ok", "unstable", "failed"),
                 initial=2) as t:
        for dt, outcome in [(3, "ok"), (8, "unstable"), (4, "ok"), (5, "ok")]:
            clock[0] += dt
            t.advance(outcome=outcome)
    # 3 s after the start, the first part done here (3/6): 3 s a part, 3 left, ETA 9 s; the
    # next line 10 s after it at the earliest: at 15 s, 3 parts done here (5/6), 5 s a part
    assert out.getvalue().splitlines() == [
        "  runs: 3/6 done (ok 1, unstable 0, failed 0), ETA 9s",
        "  runs: 5/6 done (ok 2, unstable 1, failed 0), ETA 5s",
        "  runs: 6/6 done (ok 3, unstable 1, failed 0)"]
    assert t.counts == {"ok": 3, "unstable": 1, "failed": 0}


def test_on_a_terminal_one_bar_with_the_counts():
    """A stream that is a terminal gets tqdm's bar: done/total and the outcome counts."""
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    out = Terminal()
    with Tracker(3, "runs", stream=out, every=10.0, outcomes=("ok", "unstable", "failed")) as t:
        assert t.bar is not None
        t.advance(outcome="ok")
        t.advance(outcome="unstable")
        shown = out.getvalue()
    assert "runs: 2/3" in shown and "ok 1, unstable 1, failed 0" in shown
