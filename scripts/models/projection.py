"""The fixed projection that brings a backbone of another width to the 384 floats the system publishes.

The projection P [C,384] is the top-384 eigenvectors of the (uncentred) second-moment matrix of local descriptors:
the per-position vectors of the backbone's last feature map (or its patch tokens) — PCA without centring, so a
projected vector keeps its length and two projected vectors keep their cosine as far as the kept subspace allows
(the memory centres or whitens by itself where that helps; a centring here would mix that gain into this
measurement). Local descriptors rather than pooled ones because the images the project may learn from are few:
each crop gives H·W of them.

The images are fixed and the project's own: scikit-image's sample photos (scripts/fetch-models' images/skimage:
astronaut, chelsea, coffee, motorcycle_left, motorcycle_right, rocket, hubble_deep_field, retina, ihc), each
scaled so its short side is 1, 1.5, 2 and 3 times the model's input size, cut into a grid of input-size squares
that covers it, and every square also mirrored. Never an image a test or an evaluation asks about.

P is deterministic given the images and the model (eigenvector signs fixed: each vector's largest component is
positive); it is written into the model file as a MatMul initializer, `NAME_384 = NAME · P`.
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

DIM = 384
SCALES = (1.0, 1.5, 2.0, 3.0)
PHOTO_EXTS = (".png", ".jpg", ".jpeg")


def converter_parser(doc: str, wheel: str, out: str):
    """The command line every converter shares: --wheel (the PyPI file), --images (the sample photos the
    projection is fitted on), --out (the ONNX file to write)."""
    import argparse

    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--wheel", required=True, help=wheel)
    ap.add_argument("--images", required=True, help="folder of scikit-image's sample photos (the projection's)")
    ap.add_argument("--out", required=True, help=f"where to write {out}")
    return ap


def fit_crops(images: str, size: int, mean, std, scales=SCALES, step: int | None = None):
    """The fixed fitting crops described above, normalised `(x/255 - mean) / std`, each [3,size,size] float32,
    one at a time. With `step`, neighbouring squares are at most `step` pixels apart (they overlap), for a
    descriptor of which each crop gives one only."""
    from PIL import Image

    names = sorted(n for n in os.listdir(images) if n.lower().endswith(PHOTO_EXTS)) if os.path.isdir(images) else []
    if not names:
        sys.exit(f"projection: no photos in {images}; run scripts/fetch-models --only images first")
    mean = np.asarray(mean, dtype=np.float32)
    std = np.asarray(std, dtype=np.float32)
    for name in names:
        with Image.open(os.path.join(images, name)) as im:
            im = im.convert("RGB")
            for f in scales:
                short = round(size * f)
                w, h = im.size
                k = short / min(w, h)
                nw, nh = max(size, round(w * k)), max(size, round(h * k))
                scaled = im.resize((nw, nh), Image.BILINEAR)
                for top in _grid(nh, size, step or size):
                    for left in _grid(nw, size, step or size):
                        crop = scaled.crop((left, top, left + size, top + size))
                        for c in (crop, crop.transpose(Image.FLIP_LEFT_RIGHT)):
                            x = (np.asarray(c, dtype=np.float32) / 255.0 - mean) / std
                            yield np.ascontiguousarray(x.transpose(2, 0, 1), dtype=np.float32)


def _grid(length: int, size: int, step: int) -> list[int]:
    """Offsets of the fewest `size` windows that cover `length`, evenly spread, at most `step` apart."""
    n = max(1, math.ceil((length - size) / step) + 1)
    if n == 1:
        return [(length - size) // 2]
    return [round(i * (length - size) / (n - 1)) for i in range(n)]


def run(model: onnx.ModelProto, outputs: list[str], crops, batch: int = 8) -> list[np.ndarray]:
    """The named outputs of `model` on every crop of the iterable `crops`, concatenated over batches."""
    import onnxruntime as ort

    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    parts: list[list[np.ndarray]] = [[] for _ in outputs]
    pending: list[np.ndarray] = []

    def flush() -> None:
        for part, y in zip(parts, sess.run(outputs, {"input_image": np.stack(pending)})):
            part.append(y)
        pending.clear()

    for crop in crops:
        pending.append(crop)
        if len(pending) == batch:
            flush()
    if pending:
        flush()
    return [np.concatenate(p) for p in parts]


def fit_basis(local: np.ndarray, who: str, dim: int = DIM) -> np.ndarray:
    """P [C,dim]: the top `dim` eigenvectors of the second moment of `local` [N,C]; prints the energy kept."""
    n, c = local.shape
    if c <= dim:
        sys.exit(f"{who}: descriptors have {c} dimensions, no projection to {dim} is needed")
    if n < 2 * dim:
        sys.exit(f"{who}: {n} descriptors are too few to fix a projection to {dim} dimensions")
    x = local.astype(np.float64)
    values, vectors = np.linalg.eigh(x.T @ x / n)
    order = np.argsort(values)[::-1]
    values, vectors = values[order], vectors[:, order[:dim]]
    signs = np.sign(vectors[np.argmax(np.abs(vectors), axis=0), np.arange(dim)])
    vectors *= np.where(signs == 0, 1.0, signs)
    kept = float(values[:dim].sum() / values.sum())
    print(f"{who}: projection {c} -> {dim} fitted on {n} descriptors; second moment kept {kept:.4f}")
    return vectors.astype(np.float32)


def add_projection(model: onnx.ModelProto, sources: list[str], p: np.ndarray, drop: list[str]) -> onnx.ModelProto:
    """`model` with an output `S_384 = S · p` for each source output S, and the outputs in `drop` removed."""
    model.graph.initializer.append(numpy_helper.from_array(p, "projection_384"))
    for s in sources:
        model.graph.node.append(helper.make_node("MatMul", [s, "projection_384"], [f"{s}_384"], name=f"{s}_384"))
        model.graph.output.append(helper.make_tensor_value_info(f"{s}_384", TensorProto.FLOAT, ["batch_size", DIM]))
    keep = [o for o in model.graph.output if o.name not in drop]
    del model.graph.output[:]
    model.graph.output.extend(keep)
    onnx.checker.check_model(model)
    return model


def report_pooled(pooled: dict[str, np.ndarray], p: np.ndarray, who: str) -> None:
    """How well each pooled feature of the fitting crops survives the projection (cosine to its reconstruction)."""
    for name, x in pooled.items():
        y = x @ p @ p.T
        cos = np.sum(x * y, axis=1) / (np.linalg.norm(x, axis=1) * np.linalg.norm(y, axis=1) + 1e-12)
        print(f"{who}: {name} of the fitting crops after the projection: cosine to the original mean "
              f"{cos.mean():.4f}, min {cos.min():.4f}")


def project_cnn(model: onnx.ModelProto, images: str, size: int, mean, std, who: str) -> onnx.ModelProto:
    """A CNN file made by cnn_onnx.make_model, with `features_384` and `features_gem_384` added and its
    `feature_map` output removed again; the projection is fitted on the feature map of the fitting crops."""
    from cnn_onnx import FEATURE_MAP, POOLED

    crops = fit_crops(images, size, mean, std)
    fmap, *pooled = run(model, [FEATURE_MAP, *POOLED], crops)
    local = fmap.transpose(0, 2, 3, 1).reshape(-1, fmap.shape[1])
    p = fit_basis(local, who)
    report_pooled(dict(zip(POOLED, pooled)), p, who)
    return add_projection(model, list(POOLED), p, drop=[FEATURE_MAP])
