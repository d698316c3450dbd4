"""What the convolutional converters share: BatchNorm-folded convolutions as ONNX nodes, the pooled heads every
CNN backbone file exposes, and the fixed projection to 384 floats.

Every CNN file the project builds has these outputs (the vision crate's built-ins pick one by name):

    features          [B,C]    global average pool of the last feature map (C = 1280 for the shipped ones)
    features_gem      [B,C]    generalised-mean pool, p = 3: (mean over positions of x^3)^(1/3), x clamped >= 1e-6
    features_384      [B,384]  features     times the fixed projection P [C,384]
    features_gem_384  [B,384]  features_gem times the same P

P is learned once, when the file is made, by projection.fit_basis on the local (per-position) descriptors of the
last feature map over fixed crops of the sample photos; see projection.py for which images and why.
"""

from __future__ import annotations

import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
IR_VERSION = 8
GEM_P = 3.0
GEM_EPS = 1e-6
FEATURE_MAP = "feature_map"
POOLED = ("features", "features_gem")


class Builder:
    """Collects nodes and initializers; every conv gets its BatchNorm folded in.

    `pad` is "same" (TensorFlow SAME, ONNX auto_pad SAME_UPPER: the odd extra pixel goes after, as in the Lite
    models ported from TensorFlow) or "symmetric" (PyTorch's padding = kernel // 2 on every side).
    """

    def __init__(self, sd: dict[str, np.ndarray], bn_eps: float, pad: str, who: str):
        self.sd = sd
        self.bn_eps = bn_eps
        self.pad = pad
        self.who = who
        self.used: set[str] = set()
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []
        self.n = 0
        self.const("zero", np.array(0.0, dtype=np.float32))
        self.const("six", np.array(6.0, dtype=np.float32))

    def take(self, name: str) -> np.ndarray:
        if name not in self.sd:
            sys.exit(f"{self.who}: weight {name} missing from the state dict")
        self.used.add(name)
        return self.sd[name]

    def shape(self, name: str) -> tuple:
        """The shape of a weight, or () when the state dict has no such weight."""
        w = self.sd.get(name)
        return tuple(w.shape) if w is not None else ()

    def fresh(self, hint: str) -> str:
        self.n += 1
        return f"{hint}_{self.n}"

    def const(self, name: str, value: np.ndarray) -> str:
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(value), name))
        return name

    def node(self, op: str, inputs: list[str], hint: str, **attrs) -> str:
        y = self.fresh(hint)
        self.nodes.append(helper.make_node(op, inputs, [y], name=y, **attrs))
        return y

    def conv_bn(self, x: str, conv: str, bn: str, stride: int, groups: int, act: bool) -> str:
        """Conv (no bias) + BatchNorm folded into one Conv, then ReLU6 when `act`."""
        w = self.take(f"{conv}.weight").astype(np.float64)
        gamma = self.take(f"{bn}.weight").astype(np.float64)
        beta = self.take(f"{bn}.bias").astype(np.float64)
        mean = self.take(f"{bn}.running_mean").astype(np.float64)
        var = self.take(f"{bn}.running_var").astype(np.float64)
        self.used.add(f"{bn}.num_batches_tracked")
        scale = gamma / np.sqrt(var + self.bn_eps)
        wn = self.const(f"{conv}.weight_folded", (w * scale[:, None, None, None]).astype(np.float32))
        bn_ = self.const(f"{conv}.bias_folded", (beta - mean * scale).astype(np.float32))
        k = w.shape[2]
        if self.pad == "same":
            padding = {"auto_pad": "SAME_UPPER"}
        else:
            padding = {"pads": [k // 2] * 4}
        y = self.node("Conv", [x, wn, bn_], conv.replace(".", "_"), kernel_shape=[k, k], strides=[stride, stride],
                      group=groups, **padding)
        return self.node("Clip", [y, "zero", "six"], "relu6") if act else y

    def pooled_heads(self, x: str) -> None:
        """The feature map `x` [B,C,H,W] as `feature_map`, and its average and GeM pools as `features(_gem)`."""
        self.nodes.append(helper.make_node("Identity", [x], [FEATURE_MAP], name=FEATURE_MAP))
        self.const("flat_shape", np.array([0, -1], dtype=np.int64))
        gap = self.node("GlobalAveragePool", [x], "gap")
        self.nodes.append(helper.make_node("Reshape", [gap, "flat_shape"], ["features"], name="features"))
        self.const("gem_eps", np.array(GEM_EPS, dtype=np.float32))
        self.const("gem_p", np.array(GEM_P, dtype=np.float32))
        self.const("gem_inv_p", np.array(1.0 / GEM_P, dtype=np.float32))
        floor = self.node("Max", [x, "gem_eps"], "gem_floor")
        cube = self.node("Pow", [floor, "gem_p"], "gem_pow")
        mean = self.node("GlobalAveragePool", [cube], "gem_mean")
        flat = self.node("Reshape", [mean, "flat_shape"], "gem_flat")
        self.nodes.append(helper.make_node("Pow", [flat, "gem_inv_p"], ["features_gem"], name="features_gem"))

    def unused(self) -> list[str]:
        return sorted(set(self.sd) - self.used)


def make_model(b: Builder, name: str, size: int, channels: int, extra_outputs: list, doc: str) -> onnx.ModelProto:
    """The graph of `b` with input `input_image` [B,3,size,size] and the pooled outputs (plus `feature_map`, which
    projection.add_projection removes again once it has fitted the projection on it)."""
    unused = b.unused()
    if unused:
        sys.exit(f"{b.who}: weights not used by the graph (wrong architecture?): {unused[:8]}")
    outputs = [helper.make_tensor_value_info(p, TensorProto.FLOAT, ["batch_size", channels]) for p in POOLED]
    outputs += extra_outputs
    outputs.append(helper.make_tensor_value_info(FEATURE_MAP, TensorProto.FLOAT, ["batch_size", channels, "h", "w"]))
    graph = helper.make_graph(
        b.nodes,
        name,
        [helper.make_tensor_value_info("input_image", TensorProto.FLOAT, ["batch_size", 3, size, size])],
        outputs,
        b.inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = IR_VERSION
    model.producer_name = f"whatisthis scripts/models/{b.who}.py"
    model.doc_string = doc
    onnx.checker.check_model(model, full_check=True)
    return model
