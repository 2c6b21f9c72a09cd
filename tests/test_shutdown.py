"""The shutdown handler: a burst of signals is one request; a deferred block is never cut short."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator

import pytest

from services.runtime import shutdown
from services.runtime.shutdown import Shutdown


class Flag:
    running = True


@pytest.fixture(autouse=True)
def _restore() -> Iterator[None]:
    old = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    yield
    signal.signal(signal.SIGTERM, old[0])
    signal.signal(signal.SIGINT, old[1])


def _signal(sig: int = signal.SIGTERM) -> None:
    os.kill(os.getpid(), sig)
    time.sleep(0.01)  # the Python-level handler runs at the next bytecode


def test_first_signal_clears_the_flag_and_a_burst_is_one_request() -> None:
    flag = Flag()
    shutdown.install(flag)
    _signal()
    assert not flag.running
    for _ in range(5):  # parent-death signals, one per thread of the dying launcher
        _signal()
    _signal(signal.SIGINT)  # Ctrl-C plus the launcher's SIGTERM


def test_a_repeat_after_the_grace_escalates(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(shutdown, "REPEAT_GRACE", 0.05)
    flag = Flag()
    shutdown.install(flag)
    _signal()
    time.sleep(0.1)
    with pytest.raises(Shutdown):
        _signal()


def test_without_a_flag_the_first_signal_raises_and_its_burst_does_not() -> None:
    shutdown.install()
    with pytest.raises(Shutdown):
        _signal()
    _signal()  # inside the grace: the launcher is already stopping


def test_deferred_block_finishes_then_raises(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(shutdown, "REPEAT_GRACE", 0.0)
    shutdown.install()
    done: list[str] = []
    with pytest.raises(Shutdown), shutdown.deferred():
        _signal()
        done.append("summary")
        _signal()
        done.append("footer")
    assert done == ["summary", "footer"]


def test_ignore_from_now() -> None:
    shutdown.install()
    shutdown.ignore_from_now()
    _signal()
    _signal(signal.SIGINT)
