"""Builds the replay scenario from steps.json: one 640x480 image and one 16 kHz mono wav per step.

    make_scenario.py --steps steps.json --photos DIR --out DIR

Images are the step's photo in the given view (plain, flip: mirrored, crop: the central 70 %, rotate: 12 degrees),
cover-scaled to 640x480. Each wav is `lead_seconds` of silence, the utterance spoken by espeak-ng (slow, with word
gaps, which Whisper tiny.en transcribes reliably), and silence to fill `step_seconds`. Writes scenario.json
(the steps with their file names) beside them. Needs Pillow, espeak-ng and sox.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import wave

from PIL import Image, ImageOps

W, H, RATE = 640, 480, 16000


def view(img: Image.Image, kind: str) -> Image.Image:
    img = img.convert("RGB")
    if kind == "flip":
        img = ImageOps.mirror(img)
    elif kind == "crop":
        w, h = img.size
        dx, dy = int(w * 0.15), int(h * 0.15)
        img = img.crop((dx, dy, w - dx, h - dy))
    elif kind == "rotate":
        img = img.rotate(12, resample=Image.BICUBIC, expand=False, fillcolor=(128, 128, 128))
    elif kind != "plain":
        raise SystemExit(f"unknown view {kind!r}")
    return ImageOps.fit(img, (W, H), method=Image.BICUBIC)


def speak(text: str, lead: float, total: float, out: str) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        raw = os.path.join(tmp, "raw.wav")
        subprocess.run(["espeak-ng", "-v", "en-us", "-s", "130", "-g", "8", "-w", raw, text], check=True)
        voiced = os.path.join(tmp, "voiced.wav")
        subprocess.run(["sox", raw, "-r", str(RATE), "-c", "1", "-b", "16", voiced], check=True)
        with wave.open(voiced) as w:
            n = w.getnframes()
            frames = w.readframes(n)
    lead_n = int(lead * RATE)
    total_n = max(int(total * RATE), lead_n + n + int(0.5 * RATE))
    silence = b"\x00\x00"
    with wave.open(out, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(RATE)
        w.writeframes(silence * lead_n + frames + silence * (total_n - lead_n - n))
    return n / RATE


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", required=True)
    ap.add_argument("--photos", required=True)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    spec = json.load(open(a.steps))
    images = os.path.join(a.out, "images")
    audio = os.path.join(a.out, "audio")
    os.makedirs(images, exist_ok=True)
    os.makedirs(audio, exist_ok=True)
    steps = []
    for i, s in enumerate(spec["steps"]):
        src = os.path.join(a.photos, s["photo"])
        if not os.path.exists(src):
            print(f"make_scenario: missing photo {src}: run scripts/fetch-models --only images", file=sys.stderr)
            return 1
        img_name = f"step-{i:02d}.png"
        view(Image.open(src), s["view"]).save(os.path.join(images, img_name))
        wav_name = f"step-{i:02d}.wav"
        secs = speak(s["say"], spec["lead_seconds"], spec["step_seconds"], os.path.join(audio, wav_name))
        steps.append(dict(s, image=img_name, wav=wav_name, speech_seconds=round(secs, 3)))
        print(f"[make-scenario] step {i:2d}: {s['say']!r:28} {s['photo']} ({s['view']})", file=sys.stderr)
    out = dict(spec, steps=steps)
    with open(os.path.join(a.out, "scenario.json"), "w") as f:
        json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
