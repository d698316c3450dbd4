# The Python side of `bench python`: bbprobe's bench-read and bench-write (services/tools/blackboard-probe/src/
# bench.rs) on the whatisthis package, taking the same options and printing the same JSON, so that a Python
# writer or reader stands in a row beside the Rust one.
#
#   python python_probe.py bench-read  --kind features|frame --key KEY --count N [--max-seconds S] [--read-again-to F]
#   python python_probe.py bench-write --kind features|frame --key KEY --count N --pause-us P [--size WxH] [--fill]
#
# The reader's stages are bbprobe's: writer's stamp → accepted by the daemon, accepted → the wait returned, woken →
# the array in hand (the read itself: for a frame, a view of the sample, whatever its size). Neither side touches
# the elements it reads, as bbprobe does not.
#
# --read-again-to F: after each timed read, read the same payload once more at once and write that second read's
# quantiles to F as JSON. The first read after a wake runs on whatever the caches hold then (after a 4K frame's copy
# by the writer, little of this process); the second runs the same code warm, so it shows what the read itself
# costs at each size.
#
# --fill is bbprobe's option (write every element); write_frame and write_features always copy the whole array.
import argparse
import json
import time

import numpy as np

import whatisthis


def stage(ns):
    if not ns:
        return {"p50_us": 0.0, "p90_us": 0.0, "p99_us": 0.0, "max_us": 0.0}
    us = np.asarray(ns, np.float64) / 1e3
    p50, p90, p99 = np.quantile(us, [0.5, 0.9, 0.99], method="higher")
    return {"p50_us": float(p50), "p90_us": float(p90), "p99_us": float(p99), "max_us": float(us.max())}


def read(space, a):
    read_payload = space.read_frame if a.kind == "frame" else space.read_features
    trigger = space.trigger(a.key)
    read_payload(a.key)  # subscribes now, before the writer starts
    print(json.dumps({"ready": True}), flush=True)
    total, to_daemon, to_wake, to_hand, again = [], [], [], [], []
    missing = last_seq = 0
    start = time.monotonic()
    while last_seq < a.count and time.monotonic() - start < a.max_seconds:
        if trigger.wait(0.1) == 0:
            continue
        woke = time.monotonic_ns()
        payload = read_payload(a.key)
        in_hand = time.monotonic_ns()
        if payload is None:
            missing += 1
            continue
        base = payload.base
        header = base.header
        if header["seq"] == last_seq:
            continue
        last_seq = header["seq"]
        if a.read_again_to:
            before = time.monotonic_ns()
            second = read_payload(a.key)
            again.append(max(time.monotonic_ns() - before, 1))
            del second
        stamped, accepted = header["written_ns"], base.accepted_ns
        total.append(max(in_hand - stamped, 1))
        to_daemon.append(max(accepted - stamped, 1))
        to_wake.append(max(woke - accepted, 1))
        to_hand.append(max(in_hand - woke, 1))
        del payload, base
    out = {"n": len(total), "missing": missing, **stage(total),
           "mean_us": float(np.mean(total) / 1e3) if total else 0.0,
           "stages": {"to_daemon": stage(to_daemon), "to_wake": stage(to_wake), "to_hand": stage(to_hand)}}
    if a.read_again_to:
        with open(a.read_again_to, "w") as f:
            json.dump({"n": len(again), **stage(again)}, f)
    print(json.dumps(out), flush=True)


def write(space, a):
    width, height = (int(x) for x in a.size.split("x"))
    if a.kind == "frame":
        data = np.zeros((height, width, 3), np.uint8)
    else:
        data = np.zeros(384, np.float32)
    start = time.monotonic()
    for i in range(1, a.count + 1):
        data.flat[0] = i % 256 if a.kind == "frame" else i
        if a.kind == "frame":
            space.write_frame(data, frame_seq=i, key=a.key, validity=1.0)
        else:
            space.write_features(data, model="bench", frame_seq=i, frame_captured_ns=time.monotonic_ns(),
                                 key=a.key, validity=1.0)
        time.sleep(a.pause_us / 1e6)
    print(json.dumps({"written": a.count, "seconds": time.monotonic() - start}), flush=True)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("command", choices=["bench-read", "bench-write"])
    parser.add_argument("--kind", choices=["features", "frame"], required=True)
    parser.add_argument("--key", default="bench")
    parser.add_argument("--count", type=int, default=10000)
    parser.add_argument("--pause-us", type=int, default=1000)
    parser.add_argument("--max-seconds", type=float, default=120.0)
    parser.add_argument("--size", default="640x480", help="a frame's width x height")
    parser.add_argument("--fill", action="store_true", help="bbprobe's option; the Python writer always copies it all")
    parser.add_argument("--read-again-to", help="reader: time a second read of each payload, write it here")
    a = parser.parse_args()
    space = whatisthis.Space("bench-python", wait=10)
    (read if a.command == "bench-read" else write)(space, a)


if __name__ == "__main__":
    main()
