"""`make golden`: recompute every golden case (cases.py) and write hashes.json.

    python tests/golden/make_golden.py [--only NAME ...]

A case keeps one record (hash and versions) per set of versions it was computed under: a run
replaces the record of this machine's versions and keeps the others. A regenerated hash goes
in a commit of its own that says why it changed (README.md here).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import cases  # noqa: E402

import taichi_swarm as ts  # noqa: E402

COMMAND = "make golden  (python tests/golden/make_golden.py)"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", nargs="+", metavar="NAME", help="recompute only these cases")
    p.add_argument("--out", default=str(HERE / "hashes.json"))
    args = p.parse_args(argv)
    ts.init("cpu", fast_math=False)  # golden bits are the deterministic setting's
    path = Path(args.out)
    old = json.loads(path.read_text()) if path.exists() else {"cases": {}}
    names = list(cases.cases())
    unknown = sorted(set(args.only or []) - set(names))
    if unknown:
        print(f"error: --only: unknown case(s) {', '.join(unknown)}", file=sys.stderr)
        return 2
    here = cases.versions()
    out = {"command": COMMAND, "cases": {}}
    for name in names:
        kept = old["cases"].get(name, {}).get("records", [])
        deps = cases.depends(name)
        mine = {k: here[k] for k in deps}
        if args.only and name not in args.only and kept:
            out["cases"][name] = {"records": kept}
            continue
        sha = cases.compute(name)
        # a record made under other versions (another machine's) stays beside this one
        others = [r for r in kept if r["versions"] != mine and set(r["versions"]) == set(deps)]
        was = next((r["sha256"] for r in kept if r["versions"] == mine), None)
        out["cases"][name] = {"records": [{"sha256": sha, "versions": mine}, *others]}
        print(f"{name}: {sha[:16]}" + ("" if was in (None, sha) else f" (was {was[:16]})"))
    path.write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")
    print(f"written: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
