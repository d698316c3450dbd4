#!/usr/bin/env python3
"""Lists the blackboard's entries like `bb list`: key, type, age, validity left, priority, writer, rate.

    python examples/python/list.py [--domain D] [--all]
"""

import argparse

import whatisthis


def seconds(s):
    return "-" if s is None else f"{s:.2f}s"


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--domain", default=None)
    parser.add_argument("--all", action="store_true", help="show invalid entries too")
    parser.add_argument("--wait", type=float, default=2.0, help="seconds to wait for the daemon")
    args = parser.parse_args()
    try:
        space = whatisthis.Space("list", domain=args.domain, wait=args.wait)
    except whatisthis.DaemonUnavailable as e:
        raise SystemExit(f"list.py: {e}")
    print(f"{'key':<18} {'type':<9} {'age':>8} {'left':>8} {'prio':>5} {'writer':<14} {'rate':>7}  value")
    for e in sorted(space.entries(), key=lambda e: e.key):
        if not (e.valid or args.all):
            continue
        value = e.value if e.value is not None else (f"[{e.payload_len} elements]" if e.payload_len else "")
        print(f"{e.key:<18} {e.kind:<9} {seconds(e.age):>8} {seconds(e.validity_left):>8} {e.priority:>5.1f} "
              f"{e.writer:<14} {e.rate_hz:>6.1f}/s  {value}")


if __name__ == "__main__":
    main()
