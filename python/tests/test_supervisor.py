"""A Python agent under the real supervisor: the Rust perception agent swapped mid-session for the Python one
(`swap perception --with 'python examples/python/perception.py'`, the README's command: `python` is the project
venv's, the script's path the project root's) while the dialogue goes on and stays right; then the Python agent
killed and restarted by its policy, with its status and its log."""

import json
import os
import pathlib
import signal
import subprocess
import tempfile
import time

import pytest

from conftest import BIN_DIR, CACHE, REPO, binary, wait_until


def supervisor(domain, *args, check=True):
    out = subprocess.run([binary("supervisor"), *args], env=domain.env, capture_output=True, text=True,
                         timeout=60)
    if check:
        assert out.returncode == 0, f"supervisor {' '.join(args)}: {out.stdout}{out.stderr}"
    return out


def agent(domain, name):
    status = json.loads(supervisor(domain, "status", "--json").stdout)
    return next(a for a in status["agents"] if a["name"] == name)


def process_set(path, photos, memory):
    """The daemon, the camera on one photo, Rust perception (one thread, as the Python one) and the controller
    without a voice; agents run in the project root."""
    agents = [
        ("camera", ["--source", f"folder:{photos}/cat", "--fps", "5", "--size", "320x240"]),
        ("perception", ["--model", "mobilenetv2-384", "--threads", "1"]),
        ("controller", ["--memory", memory, "--voice", "none"]),
    ]
    text = (f'[supervisor]\nbin_dirs = ["{BIN_DIR}"]\nworkdir = "{REPO}"\nstop_timeout = 3\n\n'
            '[defaults]\nrestart = "on-failure"\nbackoff_initial = 0.1\nmin_uptime = 0.5\n\n'
            '[[agent]]\nname = "blackboardd"\nbinary = "blackboardd"\nrestart = "always"\n\n')
    for name, args in agents:
        text += f"[[agent]]\nname = {json.dumps(name)}\nbinary = {json.dumps(name)}\nargs = {json.dumps(args)}\n\n"
    path.write_text(text)


def fresh_features(space, writer_pid):
    """Waits for two feature vectors of `writer_pid` written after now: the first may be of a frame in flight."""
    start = space.entry("features").seq if space.entry("features") else 0
    wait_until(lambda: (e := space.entry("features")) and e.writer_pid == writer_pid and e.seq >= start + 2,
               timeout=60, what=f"features of pid {writer_pid}")


def show(domain, space, photos, what):
    """Swaps the camera for one showing `what`, and waits for features of its frames."""
    old = agent(domain, "camera")["pid"]
    supervisor(domain, "swap", "camera", "--with",
               f"camera --source folder:{photos}/{what} --fps 5 --size 320x240")
    camera = wait_until(lambda: (a := agent(domain, "camera"))["pid"] not in (None, old) and a,
                        what="the new camera")
    wait_until(lambda: (e := space.entry("camera")) and e.writer_pid == camera["pid"] and e.valid,
               timeout=20, what="frames of the new camera")
    fresh_features(space, agent(domain, "perception")["pid"])


def say(space, text):
    """Says `text` (as the transcriber would) and returns the controller's reply."""
    wait_until(lambda: space.entry("audio") is None or not space.entry("audio").valid, what="the robot quiet")
    before = space.entry("dialogue").seq if space.entry("dialogue") else 0
    assert space.write("text", text, validity=1.0)
    entry = wait_until(lambda: (e := space.entry("dialogue")) and e.seq > before and e, what="a reply")
    return entry.value.split("\t")[1]


def test_perception_swapped_for_the_python_agent_mid_dialogue(domain):
    skimage = CACHE / "images" / "skimage"
    if not (skimage / "chelsea.png").exists() or not (CACHE / "models" / "mobilenetv2.onnx").exists():
        pytest.fail(f"{skimage} or the mobilenetv2 model is missing: run scripts/fetch-models")
    work = tempfile.TemporaryDirectory(prefix="wit-pytest-")
    root = pathlib.Path(work.name)
    for what, photo in (("cat", "chelsea.png"), ("cup", "coffee.png")):
        (root / what).mkdir()
        os.symlink(skimage / photo, root / what / photo)
    config = root / "set.toml"
    process_set(config, root, str(root / "memory.json"))
    try:
        supervisor(domain, "up", "--config", str(config))
        space = domain.space("dialogue-test")
        rust = agent(domain, "perception")
        fresh_features(space, rust["pid"])
        assert say(space, "This is a cat.") == "O.K."
        show(domain, space, root, "cup")
        assert say(space, "This is a cup.") == "O.K."

        out = supervisor(domain, "swap", "perception", "--with", "python examples/python/perception.py --threads 1")
        assert "perception" in out.stdout
        python = wait_until(lambda: (a := agent(domain, "perception"))["pid"] not in (None, rust["pid"])
                            and a["state"] == "running" and a, what="the Python perception agent")
        fresh_features(space, python["pid"])
        # What the Rust agent's features taught, the Python agent's features of the same photo name.
        assert say(space, "What is this?") == "This is a cup."
        show(domain, space, root, "cat")
        assert say(space, "What is this?") == "This is a cat."

        # Killed, it is restarted by its policy like any agent, its status and log say so.
        os.kill(python["pid"], signal.SIGKILL)
        again = wait_until(lambda: (a := agent(domain, "perception"))["pid"] not in (None, python["pid"])
                           and a["connected"] and a, timeout=30, what="the Python agent restarted")
        assert again["restarts"] == python["restarts"] + 1 and "perception.py" in again["command"], again
        fresh_features(space, again["pid"])
        assert say(space, "What is this?") == "This is a cat."
        assert "SIGKILL" in (again["last_exit"] or ""), again
        log = supervisor(domain, "logs", "perception").stdout
        assert log.count("perception.py: mobilenetv2-384") == 2, log
    finally:
        supervisor(domain, "down", check=False)
        work.cleanup()
