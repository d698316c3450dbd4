#!/usr/bin/env python3
"""Run an ONNX model on a preprocessed tensor with Python onnxruntime: the reference the Rust tests compare with.

Usage:
    $CACHE/venv/bin/python scripts/models/reference_embed.py \
        --model $CACHE/models/dinov2-s14.onnx --output cls \
        --input in.f32 --shape 1,3,224,224 --out out.f32

    --model   ONNX file
    --output  name of the model output to write (e.g. cls, tokens, features, logits)
    --input   the input tensor: a .npy file (any float dtype, shape taken from the file), or raw little-endian
              float32 (then --shape is required)
    --shape   comma-separated shape of a raw --input, e.g. 1,3,224,224 (ignored for .npy except as a check)
    --input-name  model input to feed (default: the model's only input)
    --out     where to write the output: raw little-endian float32 in C order, or .npy when the name ends .npy
    --threads intra-op threads (default 1, so results do not depend on the machine's core count)
    --optimization  onnxruntime graph optimisation: `disable` (default) or `all`. Float graphs give the same
              numbers either way (within 1e-5); a quantised graph does not (`all` fuses its dynamic quantisation
              into other kernels), so compare one with the optimisation the Rust side runs (`all`).
    --openvino  run through the OpenVINO execution provider plugin at this path (libonnxruntime_providers_
              openvino_plugin.so) with the vision crate's settings, instead of onnxruntime's CPU kernels
    --precision with --openvino: `bf16` (default) or `f32`
    --fixed-batch  specialise a symbolic batch dimension of the input to the input's batch size, as the vision
              crate does (OpenVINO compiles a static graph then, whose bf16 rounding differs from a dynamic one's)

Prints one line to stdout: "<output name> <shape, comma-separated> <out path>". By default the graph runs with
all of onnxruntime's graph optimisations disabled, so the numbers are the plain float32 reference. Exits 1 with a
message on bad input (missing file, size not matching --shape, unknown output name).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np


def fail(msg: str) -> None:
    print(f"reference_embed: {msg}", file=sys.stderr)
    sys.exit(1)


def load_input(path: str, shape: str | None) -> np.ndarray:
    if not os.path.isfile(path):
        fail(f"input {path} not found")
    want = None
    if shape:
        try:
            want = tuple(int(d) for d in shape.split(","))
        except ValueError:
            fail(f"--shape must be comma-separated integers, got {shape!r}")
    if path.endswith(".npy"):
        x = np.load(path, allow_pickle=False).astype(np.float32)
        if want is not None and x.shape != want:
            fail(f"{path} has shape {x.shape}, --shape says {want}")
        return np.ascontiguousarray(x)
    if want is None:
        fail("a raw float32 --input needs --shape")
    raw = np.fromfile(path, dtype="<f4")
    if raw.size != int(np.prod(want)):
        fail(f"{path} holds {raw.size} float32 values, --shape {want} needs {int(np.prod(want))}")
    return raw.reshape(want).astype(np.float32)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--output", required=True)
    ap.add_argument("--input", required=True)
    ap.add_argument("--shape")
    ap.add_argument("--input-name")
    ap.add_argument("--out", required=True)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--optimization", choices=["disable", "all"], default="disable")
    ap.add_argument("--openvino")
    ap.add_argument("--precision", choices=["bf16", "f32"], default="bf16")
    ap.add_argument("--fixed-batch", action="store_true")
    args = ap.parse_args()

    import onnxruntime as ort

    if not os.path.isfile(args.model):
        fail(f"model {args.model} not found (run scripts/fetch-models)")
    x = load_input(args.input, args.shape)
    opts = ort.SessionOptions()
    opts.graph_optimization_level = (
        ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        if args.optimization == "all"
        else ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    )
    opts.intra_op_num_threads = max(1, args.threads)
    opts.inter_op_num_threads = 1
    if args.fixed_batch:
        try:
            probe = ort.InferenceSession(args.model, providers=["CPUExecutionProvider"])
        except Exception as e:
            fail(f"cannot load model {args.model}: {e}")
        for i in probe.get_inputs():
            if i.shape and isinstance(i.shape[0], str):
                opts.add_free_dimension_override_by_name(i.shape[0], int(x.shape[0]))
        del probe
    providers = ["CPUExecutionProvider"]
    if args.openvino:
        import json

        if not os.path.isfile(args.openvino):
            fail(f"OpenVINO plugin {args.openvino} not found (run scripts/fetch-models --only openvino-ep)")
        ort.register_execution_provider_library("openvino", args.openvino)
        devices = [d for d in ort.get_ep_devices()
                   if d.ep_name == "OpenVINOExecutionProvider" and d.ep_metadata.get("ov_device") == "CPU"]
        if not devices:
            fail("the OpenVINO plugin offers no CPU device")
        # The vision crate's settings (services/libraries/vision/src/graph.rs, openvino_options).
        cpu = {"INFERENCE_PRECISION_HINT": args.precision, "PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": "1",
               "INFERENCE_NUM_THREADS": str(max(1, args.threads)), "ENABLE_CPU_PINNING": "NO"}
        opts.add_provider_for_devices(devices[:1], {"load_config": json.dumps({"CPU": cpu})})
        providers = None
    try:
        sess = ort.InferenceSession(args.model, opts, providers=providers)
    except Exception as e:  # onnxruntime raises its own exception types for unreadable models
        fail(f"cannot load model {args.model}: {e}")
    inputs = [i.name for i in sess.get_inputs()]
    outputs = [o.name for o in sess.get_outputs()]
    name = args.input_name or (inputs[0] if len(inputs) == 1 else None)
    if name is None or name not in inputs:
        fail(f"choose --input-name from the model's inputs {inputs}")
    if args.output not in outputs:
        fail(f"model has no output {args.output!r}; it has {outputs}")
    try:
        (y,) = sess.run([args.output], {name: x})
    except Exception as e:
        fail(f"running the model failed: {e}")
    y = np.ascontiguousarray(y, dtype="<f4")
    out_dir = os.path.dirname(os.path.abspath(args.out))
    os.makedirs(out_dir, exist_ok=True)
    if args.out.endswith(".npy"):
        np.save(args.out, y)
    else:
        y.tofile(args.out)
    print(f"{args.output} {','.join(str(d) for d in y.shape)} {args.out}")


if __name__ == "__main__":
    main()
