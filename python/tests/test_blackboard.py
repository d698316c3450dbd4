"""The paper's semantics from Python processes through the real daemon: Fig. 3, the priority rule, triggers and
the waiter, and bad input that must raise, never crash."""

import math
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import whatisthis
from conftest import wait_until


def run_py(domain, code):
    """Runs `code` in another Python process of the domain and returns what it printed."""
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        env=domain.env, capture_output=True, text=True, timeout=60,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


WRITER = """
    import sys, whatisthis
    space = whatisthis.Space("fig3-writer", wait=10)
    key, value, validity, priority = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
    print("accepted" if space.write(key, value, validity=validity, priority=priority) else "refused")
"""


def put(domain, key, value, validity=math.inf, priority=1.0):
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(WRITER), key, str(value), str(validity), str(priority)],
        env=domain.env, capture_output=True, text=True, timeout=60,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_fig3_from_python_processes(domain):
    domain.start_daemon()
    space = domain.space("fig3-reader")
    assert put(domain, "a", 2) == "accepted"
    assert space.read("a") == 2
    assert space.read("b") is None
    assert space.read("b", -1) == -1

    assert put(domain, "b", 1, validity=0.5) == "accepted"
    assert space.read("b") == 1
    time.sleep(1)
    assert space.read("b", -1) == -1

    assert put(domain, "c", 1, priority=1) == "accepted"
    assert put(domain, "c", 2, validity=0.5, priority=2) == "accepted"
    assert put(domain, "c", 3, validity=2, priority=1.5) == "refused"
    assert space.read("c") == 2
    time.sleep(1)
    assert space.read("c", 0) == 0

    # Invalidation follows the same rule; the other process sees the default.
    assert space.invalidate("a")
    assert run_py(domain, "import whatisthis; print(whatisthis.Space(wait=10).read('a', 'gone'))") == "gone"


def test_priority_refusal_and_entries(domain):
    domain.start_daemon()
    space = domain.space("prio")
    held = space.write("k", "high", validity=5, priority=2.0)
    assert isinstance(held, whatisthis.Accepted) and held and held.seq == 1
    refused = space.write("k", "low", priority=1.0)
    assert isinstance(refused, whatisthis.Refused) and not refused
    assert refused.held_priority == 2.0
    assert not space.invalidate("k", priority=1.0), "an invalidation is refused like a write"
    assert space.read("k") == "high"
    assert space.write("k", 1.5, validity=5, priority=2.0), "an equal priority is accepted"
    entry = space.entry("k")
    assert (entry.kind, entry.value, entry.seq, entry.refused, entry.writer) == ("float", 1.5, 2, 2, "prio")
    assert entry.valid and 0 < entry.validity_left <= 5
    assert [e.key for e in space.entries()] == ["k"]
    assert space.write("flag", True) and space.read("flag") is True


def test_triggers_wake_on_accepted_writes_only_and_the_waiter_runs_timers(domain):
    domain.start_daemon()
    space = domain.space("waiter")
    trigger = space.trigger("t")
    assert trigger.wait(0.05) == 0
    writer = domain.python("-c", "import whatisthis; s = whatisthis.Space(wait=10); s.write('t', 1); "
                                 "s.write('t', 2, priority=0.5, validity=1); s.write('t', 3, priority=9)")
    assert writer.wait(30) == 0
    time.sleep(0.1)
    assert trigger.poll() == 2, "the refused write fired nothing"

    waiter = space.waiter()
    assert waiter.add_trigger("t") == 0
    assert waiter.add_timer(0.05) == 0
    seen = []

    def on_wake(wake):
        seen.append((wake.kind, wake.index, wake.key))
        if wake.kind == "timer" and len(seen) == 1:
            space.write("t", 4, priority=9)
        return wake.kind == "trigger"

    waiter.run(on_wake)
    assert seen == [("timer", 0, None), ("trigger", 0, "t")]

    def fails(wake):
        raise RuntimeError("from the callback")

    with pytest.raises(RuntimeError, match="from the callback"):
        waiter.run(fails)


def test_ctrl_c_ends_a_wait_and_an_idle_waiter_run_and_python_keeps_its_handler(domain):
    domain.start_daemon()
    code = """
        import signal, time, whatisthis
        space = whatisthis.Space(wait=10)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        print("waiting", flush=True)
        start = time.monotonic()
        try:
            space.trigger("never").wait(30)
        except KeyboardInterrupt:
            print(f"interrupted after {time.monotonic() - start:.1f}", flush=True)
        print("sleeping", flush=True)
        try:
            time.sleep(30)
        except KeyboardInterrupt:
            print("python still gets ctrl-c", flush=True)
        # An idle agent's loop: nothing writes its key and its own timer is far off.
        waiter = space.waiter()
        waiter.add_trigger("never")
        waiter.add_timer(60)
        print("running", flush=True)
        start = time.monotonic()
        try:
            waiter.run(lambda wake: print(f"woken by {wake}", flush=True))
        except KeyboardInterrupt:
            print(f"run interrupted after {time.monotonic() - start:.1f}", flush=True)
    """
    p = domain.python("-c", textwrap.dedent(code), stdout=subprocess.PIPE, text=True)
    for waiting, then in [("waiting", "interrupted after"), ("sleeping", "python still gets ctrl-c"),
                          ("running", "run interrupted after")]:
        assert p.stdout.readline().strip() == waiting
        time.sleep(0.3)
        p.send_signal(signal.SIGINT)
        line = p.stdout.readline().strip()
        assert line.startswith(then), line
        if line != then:
            assert float(line.split()[-1]) < 5, f"{line} s"
    assert p.wait(10) == 0


def test_bad_input_raises_clear_exceptions(domain):
    daemon = domain.start_daemon()
    space = domain.space("bad")
    with pytest.raises(ValueError, match="shape"):
        space.write_frame(np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        space.write_frame(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError, match="uint8"):
        space.write_frame([[1, 2, 3]])
    with pytest.raises(ValueError, match="float32"):
        space.write_features(np.zeros(8, np.float64))
    with pytest.raises(ValueError, match="int16"):
        space.write_audio(np.zeros((2, 8), np.int16))
    with pytest.raises(KeyError):
        space.write("k" * 65, 1)
    with pytest.raises(KeyError):
        space.read("no spaces allowed")
    with pytest.raises(KeyError, match="frame"):
        space.read_frame("features")
    with pytest.raises(ValueError, match="priority"):
        space.write("k", 1, priority=math.nan)
    with pytest.raises(ValueError, match="priority"):
        space.write_frame(np.zeros((2, 2, 3), np.uint8), priority=math.nan)
    with pytest.raises(ValueError, match="validity"):
        space.write("k", 1, validity=-1)
    with pytest.raises(TypeError, match="bool, int, float or str"):
        space.write("k", [1, 2])
    with pytest.raises(ValueError, match="wrong type"):
        space.write("name", 3)
    with pytest.raises(ValueError, match="timeout"):
        space.trigger("k").wait(-1)
    with pytest.raises(ValueError):
        space.waiter().add_timer(math.nan)
    # After all of it the daemon serves as before.
    assert daemon.poll() is None
    assert space.write("k", 1) and space.read("k") == 1


def test_no_daemon_within_the_timeout(domain):
    start = time.monotonic()
    with pytest.raises(whatisthis.DaemonUnavailable, match="not running"):
        domain.space("alone", wait=0.3)
    assert time.monotonic() - start < 3
    # The domain fixture then finds nothing of the domain left in /dev/shm: a client that never connected
    # removes what its node made.
