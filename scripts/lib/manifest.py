#!/usr/bin/env python3
"""Record and check the files scripts/fetch-models produced, in $CACHE/manifest.json.

Usage (standard library only, so it runs before the venv exists):
    manifest.py check  CACHE REL FINGERPRINT   exit 0 when CACHE/REL exists and matches its entry, 1 otherwise
    manifest.py record CACHE REL FINGERPRINT   hash CACHE/REL and store size, sha256 and fingerprint
    manifest.py show   CACHE REL               print "sha256 size" of the recorded entry

FINGERPRINT names what the file was made from (source sha256s, converter version); a changed fingerprint makes
`check` fail so the file is rebuilt. `check` rehashes the file, so a truncated or edited file is caught too.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import tempfile
import time


def sha256_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load(cache: str) -> dict:
    path = os.path.join(cache, "manifest.json")
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except FileNotFoundError:
        return {"files": {}}
    except (OSError, ValueError) as e:
        # A damaged manifest only costs a rebuild, so warn and start over instead of failing.
        print(f"manifest: ignoring unreadable {path}: {e}", file=sys.stderr)
        return {"files": {}}
    if not isinstance(data, dict) or not isinstance(data.get("files"), dict):
        return {"files": {}}
    return data


def save(cache: str, data: dict) -> None:
    path = os.path.join(cache, "manifest.json")
    fd, tmp = tempfile.mkstemp(prefix=".manifest-", dir=cache)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2, sort_keys=True)
        f.write("\n")
    os.replace(tmp, path)


def main(argv: list[str]) -> int:
    if len(argv) < 3 or argv[0] not in ("check", "record", "show"):
        print(__doc__, file=sys.stderr)
        return 2
    cmd, cache, rel = argv[0], argv[1], argv[2]
    fingerprint = argv[3] if len(argv) > 3 else ""
    data = load(cache)
    entry = data["files"].get(rel)
    path = os.path.join(cache, rel)
    if cmd == "show":
        if not entry:
            return 1
        print(entry["sha256"], entry["size"])
        return 0
    if cmd == "check":
        if not entry or not os.path.isfile(path):
            return 1
        if entry.get("fingerprint") != fingerprint:
            print(f"manifest: {rel} was made from other sources; rebuilding", file=sys.stderr)
            return 1
        if os.path.getsize(path) != entry.get("size") or sha256_file(path) != entry.get("sha256"):
            print(f"manifest: {rel} does not match its recorded sha256/size; rebuilding", file=sys.stderr)
            return 1
        return 0
    data["files"][rel] = {
        "sha256": sha256_file(path),
        "size": os.path.getsize(path),
        "fingerprint": fingerprint,
        "made": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    save(cache, data)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
