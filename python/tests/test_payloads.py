"""Payloads between Python and the Rust agents: a Rust camera's frame read in place (zero-copy, proved by the
array's address in the camera's shared memory), Python's features naming an object for the Rust controller."""

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import whatisthis

from conftest import binary, wait_until


def mapping_of(address):
    """The /proc/self/maps line whose range holds `address`: (start, end, path)."""
    with open("/proc/self/maps") as maps:
        for line in maps:
            fields = line.split()
            start, end = (int(x, 16) for x in fields[0].split("-"))
            if start <= address < end:
                return start, end, fields[5] if len(fields) > 5 else ""
    return None


def test_a_rust_cameras_frame_is_read_in_place(domain):
    domain.start_daemon()
    domain.spawn([binary("camera"), "--source", "synthetic", "--size", "640x480", "--fps", "30"])
    space = domain.space("zero-copy")
    camera = space.trigger("camera")
    frame = wait_until(lambda: camera.wait(1) and space.read_frame(), what="a frame")

    assert frame.shape == (480, 640, 3) and frame.dtype == np.uint8
    assert not frame.flags.writeable and not frame.flags.owndata
    with pytest.raises(ValueError):
        frame[0, 0, 0] = 1
    payload = frame.base
    assert payload.writer == "camera" and payload.header["width"] == 640
    # Written, then accepted, on the clock Python's time.monotonic_ns() reads.
    assert payload.header["written_ns"] <= payload.accepted_ns <= time.monotonic_ns()
    start, end, path = mapping_of(frame.ctypes.data)
    # The pixels are in a mapping of this domain's iceoryx2 data segment, which the camera's publisher created.
    assert path.startswith(f"/dev/shm/{domain.prefix}") and path.endswith(".data"), path
    assert frame.ctypes.data + frame.nbytes <= end
    entry = space.entry("camera")
    assert entry.writer == "camera" and entry.payload_len == frame.nbytes

    # The array keeps its sample while newer frames come; a copy taken now still equals it later.
    copy = np.array(frame)
    first_seq = payload.header["frame_seq"]
    wait_until(lambda: camera.wait(1) and space.read_frame().base.header["frame_seq"] > first_seq + 3,
               what="newer frames")
    assert np.array_equal(frame, copy), "a held frame is not overwritten by newer ones"
    assert space.read_frame().ctypes.data != frame.ctypes.data
    del frame, payload


def test_a_frame_dropped_on_another_thread_gives_its_sample_back(domain, monkeypatch):
    domain.start_daemon()
    space = domain.space("threads")
    unraisable = []
    monkeypatch.setattr(sys, "unraisablehook", unraisable.append)

    def work(box):
        frame = box.pop()
        total = int(frame.sum(dtype=np.int64))  # the pixels may be read on any thread
        with pytest.raises(RuntimeError, match="thread that read"):
            frame.base.header
        del frame  # the last reference: the array and its sample go here, on the worker's thread
        return total

    assert space.read_frame("frames") is None, "nothing written yet (and the reader now subscribed)"
    with ThreadPoolExecutor(1) as pool:
        # Three times the channel's 4 borrowed samples: a sample lost with each array would stop the reads.
        for i in range(12):
            assert space.write_frame(np.full((48, 64, 3), i, np.uint8), frame_seq=i, key="frames")
            frame = space.read_frame("frames")
            assert frame is not None and frame.base.header["frame_seq"] == i
            box = [frame]
            del frame
            assert pool.submit(work, box).result() == i * 48 * 64 * 3
    assert unraisable == []


def test_a_payload_write_waits_for_its_verdict_without_the_gil(domain):
    # The daemon stopped, a write waits its whole request timeout for a verdict: another Python thread runs
    # meanwhile (with the GIL held through the wait it would not run once).
    daemon = domain.start_daemon()
    space = whatisthis.Space("gil", domain=domain.name, wait=10, request_timeout=0.5)
    frame = np.zeros((120, 160, 3), np.uint8)
    assert space.write_frame(frame, key="gil-frame")
    runs = [0]
    done = threading.Event()

    def other_thread():
        while not done.is_set():
            runs[0] += 1
            time.sleep(0.001)

    worker = threading.Thread(target=other_thread)
    worker.start()
    os.kill(daemon.pid, signal.SIGSTOP)
    try:
        before = runs[0]
        with pytest.raises(whatisthis.DaemonUnavailable):
            space.write_frame(frame, key="gil-frame")
        during = runs[0] - before
    finally:
        os.kill(daemon.pid, signal.SIGCONT)
        done.set()
        worker.join()
    assert during >= 20, f"the other thread ran {during} times during a 0.5 s wait for the verdict"
    assert space.write_frame(frame, key="gil-frame"), "the daemon answers again"


def random_view(rng, base, noise):
    v = base + noise * rng.standard_normal(base.shape).astype(np.float32)
    return (v / np.linalg.norm(v)).astype(np.float32)


def say(space, text, features):
    """Shows `features` (as perception would) and says `text` (as the transcriber would); returns the reply."""
    wait_until(lambda: space.entry("audio") is None or not space.entry("audio").valid, what="the robot quiet")
    before = space.entry("dialogue").seq if space.entry("dialogue") else 0
    assert space.write_features(features, model="python-test")
    assert space.write("text", text, validity=1.0)
    entry = wait_until(lambda: (e := space.entry("dialogue")) and e.seq > before and e, what="a reply")
    heard, replied = entry.value.split("\t")
    return replied


def test_python_features_name_an_object_for_the_rust_controller(domain):
    if shutil.which("espeak-ng") is None:
        pytest.fail("espeak-ng is missing: the controller's voice needs it (apt-get install espeak-ng)")
    domain.start_daemon()
    memory = tempfile.mkdtemp(prefix="wit-pytest-")
    try:
        controller = domain.spawn([binary("controller"), "--memory", f"{memory}/c.mem", "--voice", "none"])
        space = domain.space("python-perception")
        wait_until(lambda: (e := space.entry("speaking")) and e.writer_pid == controller.pid,
                   timeout=20, what="the controller up")
        rng = np.random.default_rng(7)
        cup, cat = (rng.standard_normal(384).astype(np.float32) for _ in range(2))
        assert say(space, "What is this?", random_view(rng, cup, 0.0)) == "I have no idea."
        assert say(space, "This is a cup.", random_view(rng, cup, 0.05)) == "O.K."
        assert say(space, "This is a cat.", random_view(rng, cat, 0.05)) == "O.K."
        assert say(space, "What is this?", random_view(rng, cup, 0.1)) == "This is a cup."
        assert space.read("name") == "cup"
        assert say(space, "What is this?", random_view(rng, cat, 0.1)) == "This is a cat."
        assert domain.stop(controller) == 0
    finally:
        shutil.rmtree(memory, ignore_errors=True)


def test_the_sample_that_woke_a_trigger_is_read_on_the_first_read(domain):
    # A one-off write (an utterance) by another process after the reader's trigger was made, and no write after
    # it: the first read_audio must see it.
    domain.start_daemon()
    space = domain.space()
    woken = space.trigger("audio")
    writer = domain.python(
        "-c",
        "import sys, numpy, whatisthis; "
        f"s = whatisthis.Space('once', domain={domain.name!r}, wait=10); "
        "sys.exit(0 if s.write_audio(numpy.arange(1600, dtype=numpy.int16)) else 3)",
    )
    assert woken.wait(10) >= 1, "no write of audio woke the trigger"
    audio = space.read_audio()
    assert audio is not None, "the utterance that woke the trigger was not there to read"
    assert list(audio[:3]) == [0, 1, 2] and len(audio) == 1600
    assert writer.wait(10) == 0
