"""Agents of the whatisthis blackboard in Python.

A ``Space`` is one process's connection to a domain's blackboard, the same client library the Rust agents use
(this package wraps it; it does not speak the protocol itself)::

    from whatisthis import Space

    space = Space("my-agent")
    if not space.write("greeting", "hello", validity=2.0, priority=1.0):
        print("refused: a higher-priority writer holds the key")
    camera = space.trigger("camera")
    while camera.wait():
        frame = space.read_frame()   # read-only H×W×3 uint8 array over the camera's shared memory, no copy
        if frame is not None:
            print(frame.shape, frame.base.header["frame_seq"])

Waits release the GIL, and Ctrl-C ends them with ``KeyboardInterrupt``.
"""

from ._native import (
    SYSTEM_KEYS,
    Accepted,
    BlackboardError,
    DaemonUnavailable,
    Entry,
    Payload,
    Refused,
    Space,
    Trigger,
    Waiter,
    Wake,
)

__all__ = [
    "SYSTEM_KEYS",
    "Accepted",
    "BlackboardError",
    "DaemonUnavailable",
    "Entry",
    "Payload",
    "Refused",
    "Space",
    "Trigger",
    "Waiter",
    "Wake",
]
