#!/usr/bin/env python3
"""Prints the name the robot shows whenever it changes (the `name` key), with the time: a minimal agent.

    python examples/python/names.py [--domain D]

Wakes on every accepted write of `name` and on a 0.5 s timer (a name that expires changes to "-" without a write).
"""

import argparse
import time

import whatisthis


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--domain", default=None)
    args = parser.parse_args()
    space = whatisthis.Space("names", domain=args.domain)
    waiter = space.waiter()
    waiter.add_trigger("name")
    waiter.add_timer(0.5)
    shown = [None]

    def on_wake(wake):
        name = space.read("name", "-")
        if name != shown[0]:
            print(f"{time.strftime('%H:%M:%S')} {name}", flush=True)
            shown[0] = name

    try:
        waiter.run(on_wake)
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
