#!/usr/bin/env python3
"""Make the int8 variant of a vision embedder, checked against the fp32 model it is made from.

Usage:
    quantize.py --method dynamic --src dinov2-s14.onnx --out dinov2-s14-int8.onnx --output cls [--images DIR]
    quantize.py --method static --src efficientnet-lite0.onnx --out efficientnet-lite0-int8.onnx \
        --output features --mean 0.5 0.5 0.5 --std 0.5 0.5 0.5 --images DIR --min-cosine 0.95

dynamic: the weights of every MatMul and Gemm become int8 (per tensor, symmetric) and activations are quantised
on the fly at run time, so no calibration data is needed. Right for a transformer, whose cost is in its MatMuls
and whose activation ranges vary from image to image. On 2 cores DINOv2 runs ~2.5x faster than fp32.

static: weights (per channel) and activations are int8 in QDQ form, with activation ranges calibrated (min/max)
on the photos in --images, each as a whole and as four corner crops, also mirrored. Right for a convolutional
network, where a dynamic quantiser would leave every Conv in float. ONNX Runtime fuses the QDQ pairs into
QLinearConv kernels (VNNI where the CPU has it).

The model's input and outputs stay float32 with the same names (`input_image` -> the --output tensor). A
self-check compares that output of both models with onnxruntime, on this machine's kernels, on every photo (and
crop): the cosine to fp32 must be at least --min-cosine (default 0.98) for each, or the file is not written. A
fixed random input is compared too and printed, as information only: noise is not what the model will see, and
on CPUs without VNNI its activations saturate the u8·s8 kernels long before a photo's do.

Either way the verdict is written beside --out as OUT.check.json ({"passed", "worst_cosine", "worst_input",
"bound", "vnni"}: whether the CPU had VNNI), which the vision crate reads to decide whether the int8 engine is
available here. Exit status: 0 passed, 3 the check failed (the model is unusable on this CPU, nothing else is
wrong), 1 any other error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

import numpy as np
import onnxruntime as ort

IMAGENET_MEAN = [0.485, 0.456, 0.406]
IMAGENET_STD = [0.229, 0.224, 0.225]


def photos(images: str | None, mean: np.ndarray, std: np.ndarray, crops: bool) -> list[tuple[str, np.ndarray]]:
    """The photos in `images` (and, with `crops`, four corner crops of each, each also mirrored), centre-cropped
    to a square and resized to 224, normalised like the agent does."""
    if not images:
        return []
    from PIL import Image

    def tensor(img: "Image.Image") -> np.ndarray:
        w, h = img.size
        s = min(w, h)
        left, top = (w - s) // 2, (h - s) // 2
        img = img.crop((left, top, left + s, top + s)).resize((224, 224), Image.BILINEAR)
        x = (np.asarray(img, dtype=np.float32) / 255.0 - mean) / std
        return x.transpose(2, 0, 1)[None].astype(np.float32)

    out = []
    for name in sorted(os.listdir(images)):
        if not name.lower().endswith((".png", ".jpg", ".jpeg")):
            continue
        img = Image.open(os.path.join(images, name)).convert("RGB")
        out.append((name, tensor(img)))
        if not crops:
            continue
        w, h = img.size
        boxes = [(0, 0, w * 2 // 3, h * 2 // 3), (w // 3, 0, w, h * 2 // 3), (0, h // 3, w * 2 // 3, h),
                 (w // 3, h // 3, w, h)]
        for i, box in enumerate(boxes):
            crop = img.crop(box)
            out.append((f"{name} crop {i}", tensor(crop)))
            out.append((f"{name} crop {i} mirrored", tensor(crop.transpose(Image.FLIP_LEFT_RIGHT))))
    return out


def cpu_has_vnni() -> bool:
    """Whether this CPU (not a masked view of it) has int8 dot-product instructions: the kernels the check ran."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line.split(":", 1)[1].split() for line in f if line.startswith("flags")), [])
    except OSError:
        return False
    return any(f in flags for f in ("avx512_vnni", "avx_vnni", "amx_int8"))


def write_check(out: str, passed: bool, worst: tuple[float, str], bound: float) -> None:
    """OUT.check.json, written atomically."""
    path = out + ".check.json"
    verdict = {"passed": passed, "worst_cosine": round(worst[0], 6), "worst_input": worst[1], "bound": bound,
               "vnni": cpu_has_vnni()}
    fd, tmp = tempfile.mkstemp(prefix=".check-", dir=os.path.dirname(os.path.abspath(path)))
    with os.fdopen(fd, "w") as f:
        json.dump(verdict, f)
        f.write("\n")
    os.replace(tmp, path)


def session(path: str) -> ort.InferenceSession:
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 2
    return ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])


def quantize_static_qdq(src: str, out: str, calibration: list[np.ndarray], work: str) -> None:
    from onnxruntime.quantization import (CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType,
                                          quantize_static)
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.rest = iter(calibration)

        def get_next(self) -> dict[str, np.ndarray] | None:
            x = next(self.rest, None)
            return None if x is None else {"input_image": x}

    # Constant folding and shape inference first, as onnxruntime's quantiser recommends; the graph has fixed
    # shapes, so the symbolic pass (which needs sympy) has nothing to add.
    pre = os.path.join(work, "pre.onnx")
    quant_pre_process(src, pre, skip_symbolic_shape=True)
    quantize_static(pre, out, Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                    calibrate_method=CalibrationMethod.MinMax)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--method", choices=["dynamic", "static"], required=True)
    ap.add_argument("--src", required=True, help="the fp32 model")
    ap.add_argument("--out", required=True, help="where to write the int8 model")
    ap.add_argument("--output", required=True, help="the feature output compared in the self-check")
    ap.add_argument("--mean", type=float, nargs=3, default=IMAGENET_MEAN, help="input normalisation mean")
    ap.add_argument("--std", type=float, nargs=3, default=IMAGENET_STD, help="input normalisation std")
    ap.add_argument("--images", help="folder of photos: the self-check's inputs, and static's calibration set")
    ap.add_argument("--min-cosine", type=float, default=0.98, help="the self-check's bound")
    args = ap.parse_args()
    tag = f"quantize ({os.path.basename(args.src)})"
    if not os.path.isfile(args.src):
        print(f"{tag}: {args.src} not found (build the fp32 model first)", file=sys.stderr)
        return 1
    if args.method == "static" and not args.images:
        print(f"{tag}: static quantisation needs --images for its calibration", file=sys.stderr)
        return 1
    mean, std = np.array(args.mean, dtype=np.float32), np.array(args.std, dtype=np.float32)
    checks = photos(args.images, mean, std, crops=args.method == "static")
    if args.method == "static" and not checks:
        print(f"{tag}: no photos in {args.images} to calibrate with", file=sys.stderr)
        return 1
    rng = np.random.default_rng(0)
    checks.insert(0, ("random", rng.standard_normal((1, 3, 224, 224), dtype=np.float32)))
    out_dir = os.path.dirname(os.path.abspath(args.out))
    with tempfile.TemporaryDirectory(prefix=".quantize-", dir=out_dir) as work:
        tmp = os.path.join(work, "int8.onnx")
        if args.method == "dynamic":
            from onnxruntime.quantization import QuantType, quantize_dynamic

            print(f"{tag}: quantising MatMul/Gemm weights to int8 (dynamic)", file=sys.stderr)
            quantize_dynamic(args.src, tmp, weight_type=QuantType.QInt8, op_types_to_quantize=["MatMul", "Gemm"])
        else:
            print(f"{tag}: quantising weights and activations to int8 (static QDQ, {len(checks) - 1} calibration "
                  "images)", file=sys.stderr)
            quantize_static_qdq(args.src, tmp, [x for name, x in checks if name != "random"], work)
        fp32, int8 = session(args.src), session(tmp)
        worst, noise = (1.0, ""), None
        for name, x in checks:
            a = fp32.run([args.output], {"input_image": x})[0][0]
            b = int8.run([args.output], {"input_image": x})[0][0]
            cos = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
            if name == "random":
                noise = cos
            else:
                worst = min(worst, (cos, name))
        if worst[1] == "":
            print(f"{tag}: no photos to check against (--images)", file=sys.stderr)
            return 1
        print(f"{tag}: cosine(int8, fp32) over {len(checks) - 1} photos: worst {worst[0]:.4f} ({worst[1]}); "
              f"random input (information only): {noise:.4f}", file=sys.stderr)
        if worst[0] < args.min_cosine:
            write_check(args.out, False, worst, args.min_cosine)
            if os.path.exists(args.out):
                os.remove(args.out)
            print(f"{tag}: worst cosine {worst[0]:.4f} < {args.min_cosine} on this CPU; not writing {args.out}",
                  file=sys.stderr)
            return 3
        os.replace(tmp, args.out)
        write_check(args.out, True, worst, args.min_cosine)
    print(f"{tag}: wrote {args.out} ({os.path.getsize(args.out):,} bytes)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
