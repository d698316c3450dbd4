#!/usr/bin/env python3
"""The perception agent in Python: newest camera frame in, feature vector out — a drop-in for the Rust one.

    scripts/supervisor swap perception --with 'python examples/python/perception.py'

It runs the model file the Rust agent runs (the vision crate's default, mobilenetv2-384, as defined in
config/models.toml) on onnxruntime, with the same preprocessing: the short side scaled to the input size by a
bilinear convolution over the centre square of the frame, then (value·scale − mean) / std per channel, planar NCHW
float32. Frames are read in place from the camera's shared memory (no copy) and only the newest is taken.

Needs numpy, onnxruntime and pillow (the project's venv: ~/.cache/whatisthis/venv, made by scripts/fetch-models).
"""

import argparse
import os
import pathlib
import signal
import sys
import time
import tomllib

import numpy as np
import onnxruntime
from PIL import Image

import whatisthis

REPO = pathlib.Path(__file__).resolve().parents[2]
CACHE = pathlib.Path(os.environ.get("WHATISTHIS_CACHE", pathlib.Path.home() / ".cache" / "whatisthis"))


def model_spec(config, name):
    """The [[model]] table called `name` of config/models.toml."""
    with open(config, "rb") as f:
        models = tomllib.load(f).get("model", [])
    for spec in models:
        if spec.get("name") == name:
            return spec
    known = ", ".join(m.get("name", "?") for m in models)
    sys.exit(f"perception.py: no model {name!r} in {config} (it defines {known})")


class Model:
    """One ONNX model with the vision crate's preprocessing."""

    def __init__(self, spec, threads):
        path = CACHE / "models" / spec["path"]
        if not path.exists():
            sys.exit(f"perception.py: {path} is missing: run scripts/fetch-models")
        if spec.get("feature", "cls") != "cls" or spec.get("resize", "short-side-crop") != "short-side-crop":
            sys.exit(f"perception.py: model {spec['name']}: only feature = cls and resize = short-side-crop here")
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = threads
        self.session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        self.name = spec["name"]
        self.input = spec["input"]
        self.output = spec["output"]
        self.size = int(spec["input_size"])
        self.short_side = int(spec.get("short_side", self.size))
        self.dim = int(spec["dim"])
        scale = float(spec.get("scale", 1.0 / 255.0))
        mean = np.asarray(spec["mean"], np.float32)
        std = np.asarray(spec["std"], np.float32)
        # Per-channel lookup tables, as the Rust preprocessing does: 256 values per channel.
        levels = np.arange(256, dtype=np.float32)[:, None]
        self.lut = ((levels * np.float32(scale) - mean) / std).astype(np.float32)

    def preprocess(self, frame):
        h, w, _ = frame.shape
        side = min(w, h) * self.size / self.short_side
        left, top = (w - side) / 2.0, (h - side) / 2.0
        # Pillow reads the read-only frame through the buffer protocol; the crop box is in source coordinates,
        # so only the window is resampled, as fast_image_resize does in the Rust agent.
        image = Image.frombuffer("RGB", (w, h), frame, "raw", "RGB", 0, 1)
        resized = np.asarray(image.resize((self.size, self.size), Image.Resampling.BILINEAR,
                                          box=(left, top, left + side, top + side)))
        planes = np.stack([self.lut[resized[..., c], c] for c in range(3)])
        return planes[None]

    def embed(self, frame):
        out = self.session.run([self.output], {self.input: self.preprocess(frame)})[0]
        return np.ascontiguousarray(out.reshape(-1)[: self.dim], dtype=np.float32)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--domain", default=None, help="blackboard domain (default: $WHATISTHIS_DOMAIN)")
    parser.add_argument("--model", default="mobilenetv2-384", help="a [[model]] of --model-config")
    parser.add_argument("--model-config", default=str(REPO / "config" / "models.toml"))
    parser.add_argument("--camera-key", default="camera")
    parser.add_argument("--features-key", default="features")
    parser.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    parser.add_argument("--priority", type=float, default=1.0)
    parser.add_argument("--nice", type=int, default=0, choices=range(20), metavar="0-19",
                        help="scheduling niceness, as the Rust agent's --nice (the model yields the cores to Whisper)")
    args = parser.parse_args()
    if args.nice:
        os.nice(args.nice)

    model = Model(model_spec(args.model_config, args.model), args.threads)
    # The supervisor stops agents with SIGTERM: end like Ctrl-C, so the space is closed and its memory freed.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        space = whatisthis.Space("perception", domain=args.domain)
        print(f"perception.py: {model.name} ({model.dim}-d) on {args.camera_key} → {args.features_key}",
              file=sys.stderr, flush=True)
        camera = space.trigger(args.camera_key)
        while True:
            camera.wait()
            frame = space.read_frame(args.camera_key)
            if frame is None:
                continue
            header = frame.base.header
            features = model.embed(frame)
            del frame
            space.write_features(features, key=args.features_key, priority=args.priority,
                                 frame_seq=header["frame_seq"], frame_captured_ns=header["captured_ns"],
                                 model=model.name)
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
