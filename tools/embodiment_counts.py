"""The README's counts of physics passes on the default and on the searched embodiment.

Every built-in example is run twice by the tool itself (``binary-hands run --example NAME``, its
default candidates): once with ``--search none`` (every design keeps its default, common-normal
embodiment) and once as a user runs it (the search where the default collides). Printed: one
Markdown row per example with the candidates checked, how many pass physics on each, and how many
are buildable (a certified clearance above zero). Run: ``python tools/embodiment_counts.py``.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path


def _counts(run: Path) -> tuple[int, int, int]:
    physics = json.loads((run / "physics.json").read_text())["candidates"]
    emb = json.loads((run / "embodiment.json").read_text())["candidates"]
    return len(physics), sum(c["passed"] for c in physics), sum(c["buildable"] for c in emb)


def main() -> int:
    from binary_hands.cli import main as cli
    from binary_hands.examples import names

    rows = ["| example | candidates checked | pass physics, default embodiment | pass physics, searched | "
            "buildable, default | buildable, searched |", "| --- | --- | --- | --- | --- | --- |"]
    with tempfile.TemporaryDirectory() as tmp:
        for name in names():
            got = {}
            for mode in ("none", "colliding"):
                out = Path(tmp) / f"{name}-{mode}"
                code = cli(["run", "--example", name, "-o", str(out), "--no-record", "--no-plots", "--no-progress",
                            "--search", mode])
                if code not in (0, 1):
                    print(f"{name}: run --search {mode} exited {code}", file=sys.stderr)
                    return code
                got[mode] = _counts(out)
            (n, p0, b0), (_, p1, b1) = got["none"], got["colliding"]
            rows.append(f"| {name} | {n} | {p0} | {p1} | {b0} | {b1} |")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
