#!/usr/bin/env python3
"""Check an EfficientNet-Lite0 ONNX model by classifying two scikit-image photos.

Usage:
    check_efficientnet.py --model efficientnet-lite0.onnx --images $CACHE/images/skimage

chelsea.png (a tabby cat) must land in an ImageNet cat class (281-285) and coffee.png in 967 (espresso).
Exits non-zero, saying what it got, when either does not hold. Preprocessing is the model's own: short side
resized to 224 (bilinear), centre crop 224x224, RGB, x/255 then (x-0.5)/0.5, NCHW.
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


def preprocess(path: str, size: int = 224) -> np.ndarray:
    """Short side to `size`, centre crop, RGB float32 NCHW with (x/255 - 0.5) / 0.5."""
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
    x = (x - 0.5) / 0.5
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None])


def check(model_path: str, images_dir: str) -> None:
    import onnxruntime as ort

    sess = ort.InferenceSession(model_path, providers=["CPUExecutionProvider"])
    failures = []
    for name, (ok, what) in EXPECTED.items():
        path = os.path.join(images_dir, name)
        if not os.path.exists(path):
            sys.exit(f"check_efficientnet: {path} is missing; run scripts/fetch-models --only images first")
        features, logits = sess.run(["features", "logits"], {"input_image": preprocess(path)})
        if features.shape != (1, 1280) or logits.shape != (1, 1000):
            sys.exit(f"check_efficientnet: wrong output shapes {features.shape}, {logits.shape}")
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
    args = ap.parse_args()
    check(args.model, args.images)


if __name__ == "__main__":
    main()
