#!/usr/bin/env python3
"""Check an EfficientNet-Lite ONNX model by classifying two scikit-image photos.

Usage:
    check_efficientnet.py --model efficientnet-lite0.onnx --images $CACHE/images/skimage [--size 224]

chelsea.png (a tabby cat) must land in an ImageNet cat class (281-285) and coffee.png in 967 (espresso).
Exits non-zero, saying what it got, when either does not hold. Preprocessing is the model's own: short side
resized to --size (bilinear), centre crop, RGB, x/255 then (x-0.5)/0.5, NCHW. The pooled outputs are checked too:
GeM is at least the average pool (a power mean of order 3 never falls below the arithmetic one), and each `_384`
output is its source times the file's projection.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

EXPECTED = {
    "chelsea.png": (range(281, 286), "a cat class (281-285)"),
    "coffee.png": (range(967, 968), "967 (espresso)"),
}


def preprocess(path: str, size: int = 224, mean=(0.5, 0.5, 0.5), std=(0.5, 0.5, 0.5)) -> np.ndarray:
    """Short side to `size`, centre crop, RGB float32 NCHW with (x/255 - mean) / std."""
    from PIL import Image

    with Image.open(path) as im:
        im = im.convert("RGB")
        w, h = im.size
        scale = size / min(w, h)
        nw, nh = max(size, round(w * scale)), max(size, round(h * scale))
        im = im.resize((nw, nh), Image.BILINEAR)
        left, top = (nw - size) // 2, (nh - size) // 2
        im = im.crop((left, top, left + size, top + size))
        x = np.asarray(im, dtype=np.float32) / 255.0
    x = (x - np.asarray(mean, dtype=np.float32)) / np.asarray(std, dtype=np.float32)
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None], dtype=np.float32)


POOLED = ["features", "features_gem", "features_384", "features_gem_384"]


def check(model_path: str, images_dir: str, size: int = 224) -> None:
    import onnx
    import onnxruntime as ort
    from onnx import numpy_helper

    proj = {t.name: numpy_helper.to_array(t) for t in onnx.load(model_path).graph.initializer}.get("projection_384")
    if proj is None:
        sys.exit("check_efficientnet: the model has no projection_384")

    sess = ort.InferenceSession(model_path, providers=["CPUExecutionProvider"])
    failures = []
    for name, (ok, what) in EXPECTED.items():
        path = os.path.join(images_dir, name)
        if not os.path.exists(path):
            sys.exit(f"check_efficientnet: {path} is missing; run scripts/fetch-models --only images first")
        avg, gem, avg384, gem384, logits = sess.run(POOLED + ["logits"], {"input_image": preprocess(path, size)})
        if avg.shape != (1, 1280) or gem.shape != (1, 1280) or logits.shape != (1, 1000):
            sys.exit(f"check_efficientnet: wrong output shapes {avg.shape}, {gem.shape}, {logits.shape}")
        if not np.all(gem >= avg - 1e-5):
            sys.exit(f"check_efficientnet: {name}: features_gem below features: GeM is built wrong")
        for pooled, projected in ((avg, avg384), (gem, gem384)):
            if projected.shape != (1, 384) or not np.allclose(pooled @ proj, projected, rtol=1e-4, atol=1e-4):
                sys.exit(f"check_efficientnet: {name}: a _384 output is not its source times projection_384")
        top5 = np.argsort(-logits[0])[:5].tolist()
        print(f"check_efficientnet: {name}: top-5 classes {top5}; expected top-1 {what}")
        if top5[0] not in ok:
            failures.append(f"{name} -> class {top5[0]}, expected {what}")
    if failures:
        sys.exit("check_efficientnet: FAILED, the converted model does not classify correctly: " + "; ".join(failures))
    print("check_efficientnet: ok")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--images", required=True, help="folder holding chelsea.png and coffee.png")
    ap.add_argument("--size", type=int, default=224, help="the model's input size")
    args = ap.parse_args()
    check(args.model, args.images, args.size)


if __name__ == "__main__":
    main()
