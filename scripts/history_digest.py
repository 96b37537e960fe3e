"""Record the metric histories of a few short runs, or compare two recordings: the check that a
refactor left every number of a seed as it was.

    .venv/bin/python scripts/history_digest.py record before.json     # on the old commit
    .venv/bin/python scripts/history_digest.py record after.json      # on the new one
    .venv/bin/python scripts/history_digest.py compare before.json after.json

Each run is a recipe's smoke profile at seed 5 for a few episodes, through ``grid.train.train``
(no tracking), so that the replay, the batch, the agent's and the SE-Net's updates all run.
``steps_per_second`` is a timing and is left out. ``compare`` prints, per run, whether every
metric of every episode is equal, and the keys that differ; it exits 1 when any differs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

RUNS = [  # (domain, agent, variant, episodes)
    ("robot-push-simple", "td3", "rlfd", 6),
    ("robot-push-simple", "td3", "se-rfree", 6),
    ("robot-push-simple", "td3", "gan-gcl", 6),
    ("robot-push-simple", "td3", "se-nu-rfree", 4),
    ("robot-push-simple", "sac", "se", 4),
    ("robot-push", "td3", "se", 4),
    ("pacman", "sql", "se", 3),
]
TIMINGS = {"steps_per_second"}


def record(out: Path) -> None:
    from serlfd_cli.grid.train import train
    from serlfd_cli.recipes import load_recipe, recipe_path
    from serlfd_cli.variants import get_variant

    histories = {}
    for domain, agent, variant, episodes in RUNS:
        recipe = load_recipe(
            recipe_path(domain, agent), profile="smoke", overrides=[f"train.episodes={episodes}"]
        )
        rows: list[dict] = []
        with tempfile.TemporaryDirectory() as folder:
            train(
                recipe,
                get_variant(variant),
                5,
                Path(folder),
                progress=lambda ep, m, rows=rows: rows.append(
                    {k: v for k, v in m.items() if k not in TIMINGS}
                ),
            )
        key = f"{domain}/{agent}/{variant}"
        histories[key] = rows
        digest = hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest()[:16]
        print(f"{key}: {len(rows)} episodes, {digest}", flush=True)
    out.write_text(json.dumps(histories, sort_keys=True))


def compare(before: Path, after: Path) -> int:
    a, b = json.loads(before.read_text()), json.loads(after.read_text())
    differs = False
    for key in sorted(set(a) | set(b)):
        if key not in a or key not in b:
            print(f"{key}: only in {before if key in a else after}")
            differs = True
            continue
        keys = sorted(
            {
                m
                for ra, rb in zip(a[key], b[key], strict=False)
                for m in ra | rb
                if m not in TIMINGS and ra.get(m) != rb.get(m)
            }
        )
        same = not keys and len(a[key]) == len(b[key])
        differs |= not same
        print(f"{key}: {'identical' if same else 'DIFFERS in ' + ', '.join(keys or ['length'])}")
    return 1 if differs else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("record").add_argument("out", type=Path)
    cmp = sub.add_parser("compare")
    cmp.add_argument("before", type=Path)
    cmp.add_argument("after", type=Path)
    args = ap.parse_args(argv)
    if args.command == "record":
        record(args.out)
        return 0
    return compare(args.before, args.after)


if __name__ == "__main__":
    sys.exit(main())
