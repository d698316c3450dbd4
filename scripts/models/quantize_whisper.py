#!/usr/bin/env python3
"""Make the q8_0 variant of a ggml Whisper model (as whisper.cpp's own quantiser does, written from the format).

Usage:
    quantize_whisper.py --src ggml-tiny.en.bin --out ggml-tiny.en-q8_0.bin

Every 2-D weight matrix (attention, MLP, token embedding) becomes q8_0: blocks of 32 values along a row, each
stored as an fp16 scale d = max|x| / 127 and 32 int8 values round(x / d). The convolutions stay f16 and the
biases, norms and positional embeddings f32, as whisper.cpp expects them; the header's ftype says q8_0 (7, with
ggml's quantisation version 2). The decoder reads every weight once per token, so halving their bytes is most of
the speed-up on a CPU.

A self-check reads the written file back and compares each quantised matrix with the original: the largest
error relative to its row's largest value must stay below 1/127 (half a step, plus fp16 rounding of the scale).
"""

from __future__ import annotations

import argparse
import os
import struct
import sys
import tempfile

import numpy as np

GGML_MAGIC = 0x67676D6C
FTYPE_Q8_0 = 7
QNT_VERSION = 2
QNT_VERSION_FACTOR = 1000
TYPE_F32, TYPE_F16, TYPE_Q8_0 = 0, 1, 8
BLOCK = 32
KEEP_FLOAT = {"encoder.conv1.bias", "encoder.conv2.bias", "encoder.positional_embedding",
              "decoder.positional_embedding"}  # fmt: skip


def q8_0(x: np.ndarray) -> bytes:
    """Blocks of 32: fp16 scale then 32 int8, row by row (the rows' length is a multiple of 32)."""
    blocks = x.astype(np.float32).reshape(-1, BLOCK)
    amax = np.abs(blocks).max(axis=1)
    d = (amax / 127.0).astype(np.float32)
    inv = np.divide(1.0, d, out=np.zeros_like(d), where=d != 0)
    q = np.round(blocks * inv[:, None]).clip(-127, 127).astype(np.int8)
    out = np.empty(len(blocks), dtype=[("d", "<f2"), ("qs", "i1", (BLOCK,))])
    out["d"] = d.astype(np.float16)
    out["qs"] = q
    return out.tobytes()


def dequantize(raw: bytes, n: int) -> np.ndarray:
    blocks = np.frombuffer(raw, dtype=[("d", "<f2"), ("qs", "i1", (BLOCK,))], count=n // BLOCK)
    return (blocks["qs"].astype(np.float32) * blocks["d"].astype(np.float32)[:, None]).reshape(-1)


class Reader:
    def __init__(self, data: bytes) -> None:
        self.data, self.pos = data, 0

    def take(self, n: int) -> bytes:
        if self.pos + n > len(self.data):
            raise ValueError(f"truncated at byte {self.pos}")
        b = self.data[self.pos:self.pos + n]
        self.pos += n
        return b

    def i32(self, n: int = 1) -> tuple[int, ...]:
        return struct.unpack(f"<{n}i", self.take(4 * n))


def convert(src: bytes) -> tuple[bytes, list[tuple[str, np.ndarray, bytes]]]:
    """The q8_0 file, and (name, original, quantised bytes) of every quantised matrix for the check."""
    r = Reader(src)
    out = bytearray()
    (magic,) = r.i32()
    if magic != GGML_MAGIC:
        raise ValueError("not a ggml Whisper model (bad magic number)")
    hp = list(r.i32(11))
    if hp[10] % QNT_VERSION_FACTOR != 1:
        raise ValueError(f"expected an f16 model (ftype 1), got ftype {hp[10]}")
    hp[10] = FTYPE_Q8_0 + QNT_VERSION * QNT_VERSION_FACTOR
    out += struct.pack("<i", magic) + struct.pack("<11i", *hp)
    n_mel, n_fft = r.i32(2)
    out += struct.pack("<2i", n_mel, n_fft) + r.take(4 * n_mel * n_fft)
    (n_tokens,) = r.i32()
    out += struct.pack("<i", n_tokens)
    for _ in range(n_tokens):
        (length,) = r.i32()
        out += struct.pack("<i", length) + r.take(length)
    checked = []
    while r.pos < len(src):
        n_dims, name_len, ttype = r.i32(3)
        dims = r.i32(n_dims)
        name = r.take(name_len).decode("utf-8")
        n = int(np.prod(dims))
        if ttype not in (TYPE_F32, TYPE_F16):
            raise ValueError(f"tensor {name} has type {ttype}; expected f32 or f16")
        raw = r.take(n * (4 if ttype == TYPE_F32 else 2))
        if n_dims == 2 and name not in KEEP_FLOAT and dims[0] % BLOCK == 0:
            x = np.frombuffer(raw, dtype="<f4" if ttype == TYPE_F32 else "<f2").astype(np.float32)
            raw, ttype = q8_0(x), TYPE_Q8_0
            checked.append((name, x, raw))
        out += struct.pack("<3i", n_dims, name_len, ttype) + struct.pack(f"<{n_dims}i", *dims)
        out += name.encode("utf-8") + raw
    return bytes(out), checked


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--src", required=True, help="the f16 ggml model")
    ap.add_argument("--out", required=True, help="where to write the q8_0 model")
    args = ap.parse_args()
    try:
        with open(args.src, "rb") as f:
            src = f.read()
        data, checked = convert(src)
    except (OSError, ValueError) as e:
        print(f"quantize_whisper: {args.src}: {e}", file=sys.stderr)
        return 1
    worst = (0.0, "")
    for name, x, raw in checked:
        err = np.abs(dequantize(raw, x.size) - x).reshape(-1, BLOCK)
        scale = np.abs(x).reshape(-1, BLOCK).max(axis=1)
        rel = float((err.max(axis=1) / np.where(scale > 0, scale, 1)).max())
        worst = max(worst, (rel, name))
    if not checked or worst[0] > 1.0 / 127:
        print(f"quantize_whisper: check failed ({len(checked)} matrices, worst relative error {worst[0]:.5f} in "
              f"{worst[1]})", file=sys.stderr)
        return 1
    out_dir = os.path.dirname(os.path.abspath(args.out))
    fd, tmp = tempfile.mkstemp(prefix=".whisper-q8_0-", dir=out_dir)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, args.out)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    print(f"quantize_whisper: {len(checked)} matrices to q8_0 (worst relative error {worst[0]:.5f}); wrote "
          f"{args.out} ({len(data):,} bytes)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
