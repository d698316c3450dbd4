"""The Python package's tests run the real binaries (blackboardd, camera, controller, perception) in a domain of
their own, as the Rust system tests do (services/tools/harness): named t<pid>-<n>-<tag>, its files checked gone
from /dev/shm afterwards.

The binaries come from WHATISTHIS_BIN_DIR, or the workspace's target/debug (scripts/test builds them)."""

import itertools
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import pytest

import whatisthis

REPO = pathlib.Path(__file__).resolve().parents[2]
BIN_DIR = pathlib.Path(os.environ.get("WHATISTHIS_BIN_DIR", REPO / "target" / "debug"))
CACHE = pathlib.Path(os.environ.get("WHATISTHIS_CACHE", pathlib.Path.home() / ".cache" / "whatisthis"))
_count = itertools.count()


def binary(name):
    path = BIN_DIR / name
    if not path.exists():
        pytest.fail(f"{path} is missing: build the workspace first (cargo build --workspace, or scripts/test)")
    return str(path)


class Domain:
    """One test's domain: the processes it started (stopped at the end) and its shared-memory files."""

    def __init__(self, tag):
        tag = "".join(c for c in tag if c.isalnum())[:8]
        self.name = f"t{os.getpid()}-p{next(_count)}-{tag}"
        self.prefix = f"wit_{os.getuid()}_{self.name}."
        self.env = dict(os.environ, WHATISTHIS_DOMAIN=self.name, RUST_LOG=os.environ.get("RUST_LOG", "warn"))
        self.procs = []
        self.wipe()

    def spawn(self, argv, **kwargs):
        """Starts a process in this domain; it is stopped (SIGTERM, then SIGKILL) at the end of the test."""
        kwargs.setdefault("stdout", subprocess.DEVNULL)
        p = subprocess.Popen(argv, env=self.env, stdin=subprocess.DEVNULL, **kwargs)
        self.procs.append(p)
        return p

    def start_daemon(self):
        p = self.spawn([binary("blackboardd")])
        self.space("probe", wait=10).entries()
        return p

    def space(self, name="pytest", wait=10.0):
        return whatisthis.Space(name, domain=self.name, wait=wait)

    def python(self, *args, **kwargs):
        """Starts `python ARGS…` (this interpreter, so the same package) in this domain."""
        return self.spawn([sys.executable, *args], **kwargs)

    def stop(self, p, timeout=5.0):
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        return p.returncode

    def stop_all(self):
        # The daemon (started first) goes last, as the supervisor stops it.
        for p in reversed(self.procs):
            self.stop(p)

    def shm_files(self):
        return sorted(f for f in os.listdir("/dev/shm") if f.startswith(self.prefix))

    def wipe(self):
        for f in self.shm_files():
            try:
                os.remove(os.path.join("/dev/shm", f))
            except FileNotFoundError:
                pass
        root = pathlib.Path(f"/tmp/whatisthis-{os.getuid()}")
        shutil.rmtree(root / self.name, ignore_errors=True)
        ipc = root / ".ipc"
        if ipc.is_dir():
            for f in ipc.iterdir():
                if f.name.startswith(self.prefix):
                    try:
                        f.unlink() if not f.is_dir() else shutil.rmtree(f, ignore_errors=True)
                    except FileNotFoundError:
                        pass


@pytest.fixture
def domain(request):
    """A fresh domain; at the end every process is stopped and nothing of it may be left in /dev/shm."""
    d = Domain(request.node.name)
    try:
        yield d
        d.stop_all()
        # Python objects holding shared memory are gone once collected.
        import gc

        gc.collect()
        deadline = time.monotonic() + 3
        while d.shm_files() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert d.shm_files() == [], f"left in /dev/shm: {d.shm_files()}"
    finally:
        d.stop_all()
        d.wipe()


def wait_until(check, timeout=10.0, what="the condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        # An array counts as there (its truth value is its elements').
        if value is not None and (hasattr(value, "shape") or value):
            return value
        time.sleep(0.01)
    pytest.fail(f"{what} did not hold within {timeout} s")
