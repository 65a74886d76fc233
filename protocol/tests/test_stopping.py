"""A stop signal ends a process's main loop, also when it arrives while the loop is waiting
(a handler that set a threading.Event there could deadlock: `rndf up` once hung on SIGTERM)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

LOOP = """
import sys
from rndf_protocol.stopping import StopSignal
stop = StopSignal()
print("ready", flush=True)
while not stop.wait(0.001):
    pass
print("left the loop", flush=True)
sys.exit(3)
"""


def test_sigterm_ends_a_loop_of_short_waits_every_time():
    for _ in range(10):  # an Event-based handler hung in about 1 of 10 such runs
        child = subprocess.Popen([sys.executable, "-c", LOOP], stdout=subprocess.PIPE, text=True)
        assert child.stdout.readline().strip() == "ready"
        time.sleep(0.05)
        for _ in range(3):  # repeated signals, as `timeout` and a supervisor both send
            child.send_signal(signal.SIGTERM)
        try:
            assert child.wait(10) in (3, -signal.SIGTERM)  # hung if this times out
            # a signal that lands after the loop, while the interpreter shuts down (it puts the
            # default handlers back), ends the process by SIGTERM: what it had to do is done
            assert child.stdout.read().strip() == "left the loop"
        finally:
            child.kill()


def test_a_signal_during_a_long_wait_ends_it_and_a_short_wait_times_out():
    import os
    import threading

    from rndf_protocol.stopping import StopSignal

    previous = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    try:
        stop = StopSignal()
        assert stop.wait(0.01) is False
        threading.Timer(0.1, os.kill, (os.getpid(), signal.SIGTERM)).start()
        started = time.monotonic()
        assert stop.wait(5.0) is True and time.monotonic() - started < 2.0
    finally:
        signal.signal(signal.SIGTERM, previous[0])
        signal.signal(signal.SIGINT, previous[1])
