"""SIGINT / SIGTERM turn into a stop request the loop polls between stages, so the base is stopped and the run
folder and memory are saved before the process exits (exit code 0: a requested stop is a clean stop)."""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Callable
from types import FrameType

log = logging.getLogger(__name__)


class StopRequest:
    """Installs handlers for SIGINT and SIGTERM while active; `requested` is set by the first signal.

    A second signal while shutting down is noted and ignored (Ctrl-C pressed twice in a hurry must not cut the saves
    short); a third restores the default handler's behaviour (KeyboardInterrupt for SIGINT) and says that the run
    folder may be incomplete, so a hung shutdown can still be broken. Re-entrant: the command holds it from before the
    base is opened (a signal during start-up is a clean stop too), and the loop's own `with` inside changes nothing.
    """

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal_name: str | None = None
        self._previous: dict[int, object] = {}
        self._callbacks: list[Callable[[], None]] = []
        self._depth = 0
        self._late_signals = 0  # signals received after the stop was requested

    def on_request(self, callback: Callable[[], None]) -> None:
        """Run `callback` as soon as a stop is requested (the base's `stop()`: a running motion must not finish)."""
        self._callbacks.append(callback)

    @property
    def requested(self) -> bool:
        return self.event.is_set()

    def request(self, reason: str) -> None:
        """Ask the loop to stop (also used by faults that end the episode); runs the registered callbacks once."""
        if self.event.is_set():
            return
        self.signal_name = reason
        self.event.set()
        for callback in self._callbacks:
            try:
                callback()
            except Exception as exc:  # a failing stop must not hide the others
                log.error("stop callback %r failed: %s", callback, exc)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if self.event.is_set():
            self._late_signals += 1
        if self._late_signals == 1:
            log.warning("%s again: still stopping the base and saving the run; send it once more to abort the "
                        "shutdown (the run folder may then be incomplete)", name)
            return
        if self._late_signals > 1:
            log.warning("%s again: aborting the shutdown; the run folder may be incomplete", name)
            signal.signal(signum, signal.SIG_DFL)
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            signal.raise_signal(signum)
            return
        log.warning("%s received: stopping the base and saving the run", name)
        self.request(name)

    def __enter__(self) -> StopRequest:
        self._depth += 1
        if self._depth == 1 and threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        self._depth -= 1
        if self._depth > 0:
            return
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()
