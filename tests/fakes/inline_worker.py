"""A decision worker that runs the source in the bridge's own thread, for lock-step runs.

In lock-step the SITL's clock waits for the companion, so the bridge's real-time wait for a plan
(BridgeConfig.decision_wait_s) would only make a slow machine drop plans a fast one keeps; this
worker answers every request before ``wait`` returns, whatever it takes: deterministic runs.
"""

from __future__ import annotations


class InlineWorker:
    """Same interface as firmware_bridge.bridge.DecisionWorker."""

    def __init__(self, source) -> None:
        self._source, self._inp, self._seq = source, None, 0
        self.errors, self.idle_errors, self.last_error = 0, 0, ""
        self.aheads = 0

    def request(self, inp) -> int:
        self._seq += 1
        self._inp = inp
        return self._seq

    def wait(self, seq: int, timeout_s: float):
        try:
            plan = self._source(self._inp)
        except Exception as exc:  # noqa: BLE001 — as DecisionWorker: a failing source means "no plan"
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            plan = None
        idle = getattr(self._source, "idle", None)  # as DecisionWorker, after the plan
        if idle is not None:
            try:
                idle(self.pending)
            except Exception as exc:  # noqa: BLE001
                self.idle_errors += 1
                self.last_error = f"idle: {type(exc).__name__}: {exc}"
        return True, plan

    def ahead(self, context, command) -> bool:
        """As DecisionWorker.ahead, run at once (lock-step: the next tick waits for it)."""
        hook = getattr(self._source, "ahead", None)
        if hook is None:
            return False
        self.aheads += 1
        try:
            hook(context, command)
        except Exception as exc:  # noqa: BLE001
            self.idle_errors += 1
            self.last_error = f"ahead: {type(exc).__name__}: {exc}"
        return True

    def pending(self) -> bool:
        """No request ever waits here: each is answered within its own wait()."""
        return False

    def close(self) -> None:
        pass


def inline(bridge):
    """Swap ``bridge``'s threaded worker for an InlineWorker on the same source."""
    source = bridge.worker._source
    bridge.worker.close()
    bridge.worker = InlineWorker(source)
    return bridge
