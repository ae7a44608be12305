"""The bridge's decision worker: one request at a time on its own thread, and the source's idle()
after each plan is handed over (the planner's work for the next decision)."""

from __future__ import annotations

import threading
import time

from firmware_bridge.bridge import DecisionWorker


class _Source:
    def __init__(self, idle_s: float = 0.0, idle_fails: bool = False) -> None:
        self.calls, self.idles, self.idle_threads = [], 0, set()
        self.idle_s, self.idle_fails = idle_s, idle_fails
        self.idle_started = threading.Event()

    def __call__(self, inp):
        self.calls.append(inp)
        return f"plan {inp}"

    def idle(self, pending) -> None:
        self.idle_started.set()
        self.idle_threads.add(threading.current_thread().name)
        time.sleep(self.idle_s)
        self.idles += 1
        if self.idle_fails:
            raise OSError("disk full")


class _Pieces(_Source):
    """An idle of many short pieces that asks ``pending`` before each (Planner.prepare(stop))."""

    def __init__(self) -> None:
        super().__init__()
        self.pieces_done: list[int] = []

    def idle(self, pending) -> None:
        self.idle_started.set()
        for i in range(2000):  # 10 s unless stopped
            if pending():
                break
            time.sleep(0.005)
        self.pieces_done.append(i)


def test_idle_runs_on_the_worker_after_the_plan_is_handed_over():
    src = _Source(idle_s=0.3)
    w = DecisionWorker(src)
    try:
        seq = w.request("a")
        t0 = time.perf_counter()
        assert w.wait(seq, 2.0) == (True, "plan a")
        assert time.perf_counter() - t0 < 0.25  # the plan did not wait for idle()
        assert src.idle_started.wait(2.0)
        seq = w.request("b")  # taken when idle() returns, not refused as busy
        assert seq is not None and w.wait(seq, 2.0) == (True, "plan b")
        assert src.calls == ["a", "b"] and src.idle_threads == {"decision-source"}
    finally:
        w.close()


def test_a_request_that_comes_during_idle_stops_it_at_its_next_piece():
    """idle's pending() turns true when a request has come: a source that asks it between pieces
    leaves the rest, and the request is served without waiting for the whole idle (10 s here)."""
    src = _Pieces()
    w = DecisionWorker(src)
    try:
        seq = w.request("a")
        assert w.wait(seq, 2.0) == (True, "plan a")
        assert src.idle_started.wait(2.0)
        assert not w.pending()
        seq = w.request("b")
        assert seq is not None and w.wait(seq, 20.0) == (True, "plan b")
        assert src.pieces_done[0] < 1999  # stopped at a piece: the rest did not run first
    finally:
        w.close()


def test_a_failing_idle_is_counted_and_the_worker_goes_on():
    src = _Source(idle_fails=True)
    w = DecisionWorker(src)
    try:
        for name in ("a", "b"):
            seq = w.request(name)
            assert seq is not None and w.wait(seq, 2.0) == (True, f"plan {name}")
        deadline = time.monotonic() + 2.0
        while w.idle_errors < 2 and time.monotonic() < deadline:
            time.sleep(0.001)
        assert w.idle_errors == 2 and w.errors == 0 and src.idles == 2
        assert w.last_error == "idle: OSError: disk full"
    finally:
        w.close()


def test_an_idle_without_a_parameter_is_still_called():
    """The worker's earlier protocol: idle() with no argument (a source written before pending)."""
    class Old:
        idles = 0

        def __call__(self, inp):
            return inp

        def idle(self):
            Old.idles += 1

    w = DecisionWorker(Old())
    try:
        seq = w.request(1)
        assert w.wait(seq, 2.0) == (True, 1)
        deadline = time.monotonic() + 2.0
        while Old.idles < 1 and time.monotonic() < deadline:
            time.sleep(0.001)
        assert Old.idles == 1 and w.idle_errors == 0
    finally:
        w.close()


def test_a_source_without_idle_is_served_as_before():
    w = DecisionWorker(lambda inp: inp * 2)
    try:
        seq = w.request(21)
        assert w.wait(seq, 2.0) == (True, 42) and w.errors == 0
    finally:
        w.close()


class _Dropping(_Source):
    """A source that takes ``slow_s`` over its plans marked slow and records dropped() calls."""

    def __init__(self, slow_s: float) -> None:
        super().__init__()
        self.slow_s, self.drops, self.order = slow_s, [], []

    def __call__(self, inp):
        if "slow" in inp:
            time.sleep(self.slow_s)
        self.order.append(f"plan {inp}")
        return super().__call__(inp)

    def dropped(self) -> None:
        self.drops.append(self.calls[-1])
        self.order.append("dropped")

    def idle(self, pending) -> None:
        self.order.append("idle")
        super().idle(pending)


def test_a_plan_that_comes_after_its_wait_ended_is_reported_dropped_before_idle():
    src = _Dropping(slow_s=0.3)
    w = DecisionWorker(src)
    try:
        seq = w.request("a")
        assert w.wait(seq, 2.0) == (True, "plan a")
        seq = w.request("b slow")
        assert w.wait(seq, 0.05) == (False, None)  # the bridge drops it
        deadline = time.monotonic() + 3.0
        while src.idles < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        seq = w.request("c")
        assert w.wait(seq, 2.0) == (True, "plan c")
        time.sleep(0.05)
        assert src.drops == ["b slow"] and w.dropped == 1
        assert src.order[:5] == ["plan a", "idle", "plan b slow", "dropped", "idle"]
    finally:
        w.close()


def test_a_failing_dropped_is_counted_and_the_worker_goes_on():
    class Failing(_Dropping):
        def dropped(self) -> None:
            raise RuntimeError("boom")

    src = Failing(slow_s=0.2)
    w = DecisionWorker(src)
    try:
        assert w.wait(w.request("a slow"), 0.02) == (False, None)
        deadline = time.monotonic() + 3.0
        while src.idles < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert w.idle_errors == 1 and w.last_error == "dropped: RuntimeError: boom"
        assert w.wait(w.request("b"), 2.0) == (True, "plan b")
    finally:
        w.close()


class _Ahead(_Source):
    """A source with ahead(context, command) (the tick before a decision); ``ahead_s`` per call."""

    def __init__(self, ahead_s: float = 0.0) -> None:
        super().__init__()
        self.ahead_s, self.aheads, self.order = ahead_s, [], []
        self.ahead_started = threading.Event()

    def __call__(self, inp):
        self.order.append(f"plan {inp}")
        return super().__call__(inp)

    def ahead(self, context, command) -> None:
        self.ahead_started.set()
        self.order.append(f"ahead {context}")
        time.sleep(self.ahead_s)
        self.aheads.append((context, command, threading.current_thread().name))


def _until(cond, timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.001)
    return cond()


def test_an_offer_ahead_runs_on_the_worker_with_its_context_and_command():
    src = _Ahead()
    w = DecisionWorker(src)
    try:
        assert w.ahead("tick 4", "sent")
        assert _until(lambda: len(src.aheads) == 1)
        assert src.aheads == [("tick 4", "sent", "decision-source")] and w.aheads == 1
        assert w.wait(w.request("a"), 2.0) == (True, "plan a")
    finally:
        w.close()


def test_a_request_is_taken_before_an_offer_and_a_newer_offer_replaces_an_older_one():
    """While a decision runs, two offers come: the later one is made (once), after the decision;
    a request that comes during an ahead() waits for that call only."""
    class Slow(_Ahead):
        def __call__(self, inp):
            time.sleep(0.2)
            return super().__call__(inp)

    src = Slow(ahead_s=0.2)
    w = DecisionWorker(src)
    try:
        seq = w.request("a")
        time.sleep(0.05)  # the decision is running
        w.ahead("old", 1)
        w.ahead("new", 2)
        assert w.wait(seq, 2.0) == (True, "plan a")
        assert src.ahead_started.wait(2.0)
        assert w.wait(w.request("b"), 2.0) == (True, "plan b")  # taken when that ahead() returns
        assert [a[:2] for a in src.aheads] == [("new", 2)] and src.order == ["plan a", "ahead new", "plan b"]
    finally:
        w.close()


def test_an_offer_to_a_source_without_ahead_is_refused_and_a_failing_one_is_counted():
    w = DecisionWorker(_Source())
    try:
        assert not w.ahead("ctx", 0) and w.aheads == 0
    finally:
        w.close()

    class Failing(_Ahead):
        def ahead(self, context, command) -> None:
            raise ValueError("bad rows")

    w = DecisionWorker(Failing())
    try:
        assert w.ahead("ctx", 0)
        assert _until(lambda: w.idle_errors == 1)
        assert w.last_error == "ahead: ValueError: bad rows"
        assert w.wait(w.request("a"), 2.0) == (True, "plan a")
    finally:
        w.close()
