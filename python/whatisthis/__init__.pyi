"""Agents of the whatisthis blackboard in Python (type stubs of the native module)."""

from typing import Callable, Optional, Union

import numpy as np
import numpy.typing as npt

Value = Union[bool, int, float, str]

#: The system keys and their declarations: (name, kind, validity in seconds or None, max elements).
SYSTEM_KEYS: list[tuple[str, str, Optional[float], int]]

class BlackboardError(RuntimeError):
    """The blackboard could not do what was asked (a full table, shared memory that failed, a file of another user)."""

class DaemonUnavailable(TimeoutError):
    """No blackboard daemon answered within the wait: start one with `scripts/supervisor up` or `blackboardd`."""

class Accepted:
    """A write the daemon accepted; true in a boolean context."""
    seq: int
    written_ns: int
    expires_ns: int
    def __bool__(self) -> bool: ...

class Refused:
    """A write the daemon refused: a valid entry of higher priority holds the key; false in a boolean context."""
    held_priority: float
    held_until_ns: int
    def __bool__(self) -> bool: ...

class Entry:
    """One entry of the table as the daemon last wrote it."""
    key: str
    kind: str
    valid: bool
    seq: int
    priority: float
    age: Optional[float]
    validity_left: Optional[float]
    writer: str
    writer_pid: int
    refused: int
    rate_hz: float
    payload_len: int
    value: Optional[Value]

class Payload:
    """The shared-memory sample under an array read from the blackboard (the array's `base`).

    Its properties are read on the thread that read the payload (elsewhere they raise RuntimeError); the array's
    data may be read on any thread, and the last array may go on any thread: its sample is then handed back and
    released by the space's thread at its next read."""
    @property
    def header(self) -> dict[str, Union[int, str]]:
        """The payload's header (frame: width, height, frame_seq, captured_ns; features: dim, frame_seq,
        frame_captured_ns, model; audio: sample_rate, candidate, start_ns, end_ns) and the writer's tag."""
    entry_seq: int  # the entry's sequence number when it was current
    accepted_ns: int  # when the daemon accepted the write that made it current (monotonic ns)
    priority: float
    writer: str

class Trigger:
    """Wakes on the accepted writes of one key."""
    @property
    def key(self) -> str: ...
    def wait(self, timeout: Optional[float] = None) -> int:
        """Waits (GIL released; Ctrl-C raises KeyboardInterrupt) up to `timeout` seconds for accepted writes;
        returns how many since the last wait or poll, 0 on timeout."""
    def poll(self) -> int:
        """Accepted writes since the last wait or poll, without waiting."""

class Wake:
    """What woke a Waiter."""
    kind: str  # "trigger" or "timer"
    index: int
    key: Optional[str]
    count: int

class Waiter:
    """Waits on several triggers and periodic timers at once: an agent's loop."""
    def add_trigger(self, key: str) -> int: ...
    def add_timer(self, period: float) -> int: ...
    def run(self, on_wake: Callable[[Wake], Optional[bool]]) -> None:
        """Calls `on_wake` for every wake-up until it returns a true value; GIL released while waiting."""

class Space:
    """A connection to the blackboard of one domain."""
    def __init__(
        self,
        name: str = "python",
        domain: Optional[str] = None,
        wait: Optional[float] = None,
        request_timeout: float = 3.0,
    ) -> None:
        """`name`: the agent's name (the writer of its entries); `domain`: default WHATISTHIS_DOMAIN or
        "default"; `wait`: seconds to wait for the daemon (None: until it comes), else DaemonUnavailable."""
    domain: str
    name: str
    client_id: int
    def read(self, key: str, default: Optional[Value] = None) -> Optional[Value]:
        """The value if the entry is valid, else `default` (the paper's read). KeyError for a bad key name."""
    def write(
        self, key: str, value: Value, validity: Optional[float] = None, priority: float = 1.0
    ) -> Union[Accepted, Refused]:
        """Writes a small value. `validity`: seconds (None: the key's declared validity, or none for an undeclared
        key; math.inf: no expiry). ValueError for a NaN priority or a negative validity."""
    def invalidate(self, key: str, priority: float = 1.0) -> Union[Accepted, Refused]: ...
    def entry(self, key: str) -> Optional[Entry]: ...
    def entries(self) -> list[Entry]: ...
    def trigger(self, key: str) -> Trigger:
        """Wakes on every accepted write of `key`; for a frame, features or audio key it also subscribes to the
        payloads, so the read after a wake finds the sample that woke it."""
    def waiter(self) -> Waiter: ...
    def sleep(self, seconds: float) -> None: ...
    def read_frame(self, key: str = "camera") -> Optional[npt.NDArray[np.uint8]]:
        """The current frame: a read-only H×W×3 uint8 array over the writer's shared memory (no copy); its
        `base` is the Payload. Copy (`numpy.array(frame)`) to keep one long: a held sample counts against the
        channel's 4 borrowed samples."""
    def read_features(self, key: str = "features") -> Optional[npt.NDArray[np.float32]]: ...
    def read_audio(self, key: str = "audio") -> Optional[npt.NDArray[np.int16]]: ...
    def write_frame(
        self, frame: npt.NDArray[np.uint8], frame_seq: Optional[int] = None, captured_ns: Optional[int] = None,
        key: str = "camera", validity: Optional[float] = None, priority: float = 1.0,
    ) -> Union[Accepted, Refused]:
        """Writes an H×W×3 uint8 (RGB) frame, copied once into a loaned shared-memory sample."""
    def write_features(
        self, features: npt.NDArray[np.float32], model: str = "", frame_seq: int = 0, frame_captured_ns: int = 0,
        key: str = "features", validity: Optional[float] = None, priority: float = 1.0,
    ) -> Union[Accepted, Refused]:
        """Writes a 1-D float32 feature vector with the model's name and the frame it came from."""
    def write_audio(
        self, samples: npt.NDArray[np.int16], sample_rate: int = 16000, start_ns: Optional[int] = None,
        end_ns: Optional[int] = None, key: str = "audio", validity: Optional[float] = None, priority: float = 1.0,
    ) -> Union[Accepted, Refused]:
        """Writes 1-D int16 audio at `sample_rate` Hz (by default an utterance ending now)."""
