#!/usr/bin/env python3
"""Transcribe a WAV file with a ggml Whisper model in plain numpy: an independent check of a converted file.

Usage:
    check_whisper.py --model $CACHE/models/ggml-tiny.en.bin --wav speech.wav [--expect "This is a cup."]

The WAV must be 16 kHz mono 16-bit PCM, at most 30 s (e.g. made with
`espeak-ng -v en-us -s 130 -g 8 -w t.wav "This is a cup." && sox t.wav -r 16000 -c 1 -b 16 cup.wav pad 0.3 0.3`).
It reads the ggml file back (header, mel filters, vocabulary, tensors), computes Whisper's log-mel spectrogram,
runs the encoder and a greedy decoder (no timestamps, English-only models) and prints the text. With --expect it
exits 1 unless the text matches exactly. Slow (seconds) and only meant to verify conversions, not for use:
the agents use whisper.cpp. GELU uses the tanh approximation, close enough for greedy decoding.
"""

from __future__ import annotations

import argparse
import struct
import sys
import wave

import numpy as np

SAMPLE_RATE, N_FFT, HOP, CHUNK = 16000, 400, 160, 30


def read_ggml(path: str):
    with open(path, "rb") as f:
        data = f.read()
    pos = 0

    def ints(n: int):
        nonlocal pos
        v = struct.unpack_from(f"<{n}i", data, pos)
        pos += 4 * n
        return v

    (magic,) = ints(1)
    if magic != 0x67676D6C:
        sys.exit(f"check_whisper: {path} is not a ggml file (magic {magic:#x})")
    keys = ["n_vocab", "n_audio_ctx", "n_audio_state", "n_audio_head", "n_audio_layer", "n_text_ctx",
            "n_text_state", "n_text_head", "n_text_layer", "n_mels", "ftype"]  # fmt: skip
    hp = dict(zip(keys, ints(11)))
    rows, cols = ints(2)
    filters = np.frombuffer(data, "<f4", rows * cols, pos).reshape(rows, cols)
    pos += 4 * rows * cols
    (n_tokens,) = ints(1)
    vocab = []
    for _ in range(n_tokens):
        (n,) = ints(1)
        vocab.append(data[pos : pos + n])
        pos += n
    tensors = {}
    while pos < len(data):
        n_dims, name_len, ftype = ints(3)
        dims = ints(n_dims)
        name = data[pos : pos + name_len].decode()
        pos += name_len
        dtype = np.dtype("<f4" if ftype == 0 else "<f2")
        count = int(np.prod(dims))
        tensors[name] = np.frombuffer(data, dtype, count, pos).reshape(tuple(reversed(dims))).astype(np.float32)
        pos += count * dtype.itemsize
    return hp, filters, vocab, tensors


def log_mel(audio: np.ndarray, filters: np.ndarray) -> np.ndarray:
    audio = np.pad(audio, (0, max(0, SAMPLE_RATE * CHUNK - len(audio))))[: SAMPLE_RATE * CHUNK]
    # torch.stft(center=True) pads by n_fft/2 on both sides, reflecting; the window is the periodic Hann.
    padded = np.pad(audio, N_FFT // 2, mode="reflect")
    window = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(N_FFT) / N_FFT)
    n_frames = 1 + (len(padded) - N_FFT) // HOP
    idx = np.arange(N_FFT)[None, :] + HOP * np.arange(n_frames)[:, None]
    spec = np.fft.rfft(padded[idx] * window, axis=1)
    power = (np.abs(spec) ** 2)[:-1].T  # Whisper drops the last frame
    mel = filters @ power
    logs = np.log10(np.maximum(mel, 1e-10))
    logs = np.maximum(logs, logs.max() - 8.0)
    return ((logs + 4.0) / 4.0).astype(np.float32)


def gelu(x):
    return 0.5 * x * (1.0 + np.tanh(0.7978845608028654 * (x + 0.044715 * x**3)))


def layer_norm(x, t, name):
    mu = x.mean(-1, keepdims=True)
    var = ((x - mu) ** 2).mean(-1, keepdims=True)
    return (x - mu) / np.sqrt(var + 1e-5) * t[f"{name}.weight"] + t[f"{name}.bias"]


def linear(x, t, name, bias=True):
    y = x @ t[f"{name}.weight"].T
    return y + t[f"{name}.bias"] if bias else y


def attention(x, kv, t, name, n_head, causal):
    q = linear(x, t, f"{name}.query")
    k = linear(kv, t, f"{name}.key", bias=False)
    v = linear(kv, t, f"{name}.value")
    n, d = q.shape
    hd = d // n_head
    scale = hd**-0.25
    q = (q * scale).reshape(n, n_head, hd).transpose(1, 0, 2)
    k = (k * scale).reshape(-1, n_head, hd).transpose(1, 2, 0)
    v = v.reshape(-1, n_head, hd).transpose(1, 0, 2)
    w = q @ k
    if causal:
        w = w + np.triu(np.full((n, n), -np.inf, dtype=np.float32), 1)
    w = np.exp(w - w.max(-1, keepdims=True))
    w /= w.sum(-1, keepdims=True)
    return linear((w @ v).transpose(1, 0, 2).reshape(n, d), t, f"{name}.out")


def conv1d(x, w, b, stride):
    # x [c_in, T], w [c_out, c_in, 3], padding 1
    xp = np.pad(x, ((0, 0), (1, 1)))
    t_out = (xp.shape[1] - 3) // stride + 1
    cols = np.stack([xp[:, k : k + stride * t_out : stride] for k in range(3)], axis=1)  # [c_in, 3, T]
    return np.einsum("oik,ikt->ot", w, cols) + b.reshape(-1, 1)


def encode(mel, t, hp):
    x = gelu(conv1d(mel, t["encoder.conv1.weight"], t["encoder.conv1.bias"], 1))
    x = gelu(conv1d(x, t["encoder.conv2.weight"], t["encoder.conv2.bias"], 2)).T
    x = x + t["encoder.positional_embedding"][: x.shape[0]]
    for i in range(hp["n_audio_layer"]):
        p = f"encoder.blocks.{i}"
        h = layer_norm(x, t, f"{p}.attn_ln")
        x = x + attention(h, h, t, f"{p}.attn", hp["n_audio_head"], causal=False)
        x = x + linear(gelu(linear(layer_norm(x, t, f"{p}.mlp_ln"), t, f"{p}.mlp.0")), t, f"{p}.mlp.2")
    return layer_norm(x, t, "encoder.ln_post")


def decode(audio_features, t, hp, max_tokens=64):
    eot, sot = 50256, 50257
    no_timestamps = 50362 if hp["n_vocab"] == 51864 else 50363
    tokens = [sot, no_timestamps]
    emb = t["decoder.token_embedding.weight"]
    for _ in range(max_tokens):
        x = emb[tokens] + t["decoder.positional_embedding"][: len(tokens)]
        for i in range(hp["n_text_layer"]):
            p = f"decoder.blocks.{i}"
            h = layer_norm(x, t, f"{p}.attn_ln")
            x = x + attention(h, h, t, f"{p}.attn", hp["n_text_head"], causal=True)
            h = layer_norm(x, t, f"{p}.cross_attn_ln")
            x = x + attention(h, audio_features, t, f"{p}.cross_attn", hp["n_text_head"], causal=False)
            x = x + linear(gelu(linear(layer_norm(x, t, f"{p}.mlp_ln"), t, f"{p}.mlp.0")), t, f"{p}.mlp.2")
        logits = layer_norm(x[-1:], t, "decoder.ln") @ emb.T
        logits[0, no_timestamps + 1 :] = -np.inf  # timestamps are off
        nxt = int(np.argmax(logits[0]))
        if nxt == eot:
            break
        tokens.append(nxt)
    return tokens[2:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--wav", required=True)
    ap.add_argument("--expect")
    args = ap.parse_args()

    with wave.open(args.wav, "rb") as w:
        if w.getframerate() != SAMPLE_RATE or w.getnchannels() != 1 or w.getsampwidth() != 2:
            sys.exit("check_whisper: the WAV must be 16 kHz mono 16-bit PCM (convert it with sox)")
        audio = np.frombuffer(w.readframes(w.getnframes()), "<i2").astype(np.float32) / 32768.0
    hp, filters, vocab, tensors = read_ggml(args.model)
    features = encode(log_mel(audio, filters), tensors, hp)
    ids = decode(features, tensors, hp)
    text = b"".join(vocab[i] for i in ids if i < len(vocab) and i < 50256).decode("utf-8", "replace").strip()
    print(text)
    if args.expect is not None and text != args.expect:
        sys.exit(f"check_whisper: got {text!r}, expected {args.expect!r}")


if __name__ == "__main__":
    main()
