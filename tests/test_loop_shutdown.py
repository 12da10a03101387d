"""`StopRequest`: a signal becomes a stop request wherever the run is, nested holders included."""

from __future__ import annotations

import signal

import pytest

from runtime.loop.shutdown import StopRequest


def test_nested_holders_keep_the_handlers_until_the_outer_one_exits() -> None:
    """The command holds the request from start-up; the loop's own `with` inside must not drop the handlers."""
    before = signal.getsignal(signal.SIGINT)
    stop = StopRequest()
    stopped = []
    stop.on_request(lambda: stopped.append("base.stop"))
    with stop:
        with stop:  # the loop's run()
            pass
        signal.raise_signal(signal.SIGINT)  # after the loop returned, while the run is being saved
        assert stop.requested and stop.signal_name == "SIGINT"
        assert stopped == ["base.stop"]
        stop.request("again")  # a second request changes nothing and stops nothing twice
        assert stop.signal_name == "SIGINT" and stopped == ["base.stop"]
    assert signal.getsignal(signal.SIGINT) is before


def test_a_second_signal_is_ignored_and_a_third_aborts_a_hung_shutdown(caplog) -> None:
    stop = StopRequest()
    with stop:
        signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGINT)  # Ctrl-C twice in a hurry: the saves go on
        assert stop.requested and "still stopping the base and saving the run" in caplog.text
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
        assert "aborting the shutdown; the run folder may be incomplete" in caplog.text
    signal.signal(signal.SIGINT, signal.default_int_handler)
