"""The recorder's and player's stop flag may be set by a signal at any bytecode of the main thread.

The recorder that would not stop (4 full runs in ~35): its SIGINT handler called
``threading.Event.set()`` while the main thread was inside that Event's ``wait()`` holding its lock,
and waited for the lock forever (docs/reliability.md, "A process that will not stop").  Here the
main thread polls ``wait(0)`` as fast as it can while a timer thread sends it SIGINT, N times;
a handler that takes a lock deadlocks within the first few hundred (with ``threading.Event`` in
its place the run did not end in 20 s, 3 runs of 3; with the flag: 2000 in ~6 s).

Tiers (issue 24): `make test` sends 200, the soak 2000.  200 are forty times what the deadlock
needed: with ``threading.Event`` (plus a no-op ``close``) in the flag's place, 12 runs of 12 hung
within their first 5 signals (the last iteration printed: none, 0, 1, 2 or 3)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

HAMMER = textwrap.dedent(
    """
    import os, random, signal, sys, threading
    from cartpole_ros.orchestration.bag.common import StopFlag
    N = int(sys.argv[1])
    for i in range(N):
        with StopFlag() as stop:
            t = threading.Timer(random.uniform(0, 0.002), os.kill, (os.getpid(), signal.SIGINT))
            t.start()
            while not stop.event.wait(0.0):
                pass
            t.join()
            assert stop.signal == signal.SIGINT
    print(f"done {N}", flush=True)
    """
)


@pytest.mark.parametrize("n", [200, pytest.param(2000, marks=pytest.mark.soak)])
def test_a_signal_during_wait_never_deadlocks_the_stop_flag(n):
    try:
        res = subprocess.run([sys.executable, "-c", HAMMER, str(n)], cwd=REPO, capture_output=True, text=True,
                             timeout=120, start_new_session=True)
    except subprocess.TimeoutExpired:  # subprocess.run has SIGKILLed it
        raise AssertionError(f"the stop flag deadlocked: {n} SIGINTs not handled in 120 s") from None
    assert res.returncode == 0 and f"done {n}" in res.stdout, res.stderr[-2000:]


def test_wait_returns_on_set_and_times_out_otherwise():
    import time

    from cartpole_ros.orchestration.bag.common import SignalSafeEvent

    ev = SignalSafeEvent()
    try:
        t = time.monotonic()
        assert ev.wait(0.05) is False and time.monotonic() - t >= 0.04
        ev.set()
        ev.set()  # again: still set, no error
        assert ev.is_set() and ev.wait(10.0) is True and ev.wait(None) is True
    finally:
        ev.close()
