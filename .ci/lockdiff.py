"""Print how the installed distributions differ from a pip constraints file.

Usage: ``python .ci/lockdiff.py constraints.txt [--freeze OUT]``. Lists every package whose
installed version is not the pinned one, every pinned package that is not installed and
every installed one that is not pinned; with ``--freeze OUT`` writes the installed versions
as a new constraints file (the header of the old one kept). Exit status 0 in every case:
the differences are information.
"""

from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def pinned(path: Path) -> dict[str, str]:
    out = {}
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)\s*==\s*([^\s;]+)", line)
        if not m:
            raise SystemExit(f"{path}: not a 'name==version' line: {line!r}")
        out[_norm(m.group(1))] = m.group(2)
    return out


def installed() -> dict[str, tuple[str, str]]:
    skip = {"pip", "rcrid", "wheel"}
    out = {}
    for dist in metadata.distributions():
        name = dist.metadata["Name"]
        if name and _norm(name) not in skip:
            out[_norm(name)] = (name, dist.version)
    return out


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    lock = Path(argv[0])
    want = pinned(lock)
    have = installed()
    rows = []
    for key in sorted(set(want) | set(have)):
        w = want.get(key)
        h = have.get(key, (key, None))[1]
        if w != h:
            rows.append((have.get(key, (key,))[0], w or "-", h or "-"))
    if rows:
        width = max(len(r[0]) for r in rows)
        print(f"{'package':<{width}}  {lock.name:>14}  {'installed':>14}")
        for name, w, h in rows:
            print(f"{name:<{width}}  {w:>14}  {h:>14}")
    else:
        print(f"installed versions are those of {lock}")
    if "--freeze" in argv:
        out = Path(argv[argv.index("--freeze") + 1])
        header = [ln for ln in lock.read_text().splitlines() if ln.startswith("#")]
        body = sorted(f"{name}=={ver}" for name, ver in have.values())
        out.write_text("\n".join(header + body) + "\n")
        print(f"wrote {out} ({len(body)} pins)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
