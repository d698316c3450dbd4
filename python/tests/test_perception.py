"""The Python perception example (examples/python/perception.py) against the Rust perception agent on the same
camera frames: the same model file and preprocessing give the same features."""

import time

import numpy as np
import pytest

from conftest import CACHE, REPO, binary

EXAMPLE = REPO / "examples" / "python" / "perception.py"


def test_python_perception_matches_the_rust_agent(domain):
    photos = CACHE / "images" / "skimage"
    if not (photos / "coffee.png").exists() or not (CACHE / "models" / "mobilenetv2.onnx").exists():
        pytest.fail(f"{photos} or the mobilenetv2 model is missing: run scripts/fetch-models")
    domain.start_daemon()
    space = domain.space("compare")
    # fp32 on both sides: the comparison is of the model file and the preprocessing, not of an engine's rounding
    # (OpenVINO's bf16, which `auto` takes on an AMX CPU, is 0.99 from fp32 on MobileNetV2).
    domain.spawn([binary("perception"), "--model", "mobilenetv2-384@cpu"])
    domain.python(str(EXAMPLE), "--features-key", "features-py", "--threads", "1")
    rust, python = space.trigger("features"), space.trigger("features-py")
    domain.spawn([binary("camera"), "--source", f"folder:{photos}", "--fps", "1"])
    got = {}
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and len([s for s in got if len(got[s]) == 2]) < 3:
        for trigger, key in ((rust, "features"), (python, "features-py")):
            if trigger.wait(0.1):
                f = space.read_features(key)
                if f is not None:
                    got.setdefault(f.base.header["frame_seq"], {})[key] = np.array(f)
    pairs = [v for v in got.values() if len(v) == 2]
    assert len(pairs) >= 3, f"features of both agents for {len(pairs)} frames in 90 s"
    for pair in pairs:
        a, b = pair["features"], pair["features-py"]
        assert a.shape == b.shape == (384,)
        cosine = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
        assert cosine > 0.995, f"cosine {cosine:.4f} between the Rust and the Python agent's features"
