"""Record the shipped demonstrations (``make demos``) through the keyboard path.

A scripted demonstrator presses keys: ``ScriptedKeys`` feeds the key it chooses at each step
(each domain's ``expert``, from the domain registry) into the same ``Collector`` a person drives from the
terminal, then ``n`` for a success and ``x`` for a failure (that seed is skipped). Pacman demos
must also show the paper's ambiguity: the capsule eaten while the ghost is near (the domain's
``demo_filter``; other episodes are skipped).
The files say ``collected_by: "scripted-keys"``: no person recorded them.

Seeds run 0, 1, 2, ... per domain; robot demos are all recorded in the ``blue_on_L1`` colour layout
(SPEC section 5: one layout only, so colour and location predicates explain them equally well).
Each domain is recorded into a staging folder and swapped in only when complete.

    python scripts/record_demos.py [--domain robot-push ...] [--out demos]
"""

from __future__ import annotations

import argparse
import io
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from serlfd_cli.collect import Collector, ScriptedKeys
from serlfd_cli.demos import DEMOS_ROOT, load_demos
from serlfd_cli.envs import DOMAINS, make_env

COUNTS = {name: spec.paper_demos for name, spec in DOMAINS.items() if spec.paper_demos}
LAYOUT = "blue_on_L1"
MAX_ATTEMPTS_PER_DEMO = 10


def record(domain: str, root: Path, first_seed: int = 0) -> dict:
    n = COUNTS[domain]
    final = root / domain
    staging = root / f".{domain}.recording"
    shutil.rmtree(staging, ignore_errors=True)
    spec = DOMAINS[domain]
    env = make_env(domain)
    transcript = io.StringIO()
    start = time.perf_counter()
    try:
        summary = Collector(
            env,
            domain,
            ScriptedKeys(
                spec.load("expert"),
                max_attempts=n * MAX_ATTEMPTS_PER_DEMO,
                accept=spec.load("demo_filter"),
            ),
            staging,
            seed=first_seed,
            episodes=n,
            reset_options={"colour_layout": LAYOUT} if LAYOUT in spec.colour_layouts else None,
            stream=transcript,
        ).run()
    finally:
        env.close()
    if len(summary.saved) != n:
        shutil.rmtree(staging, ignore_errors=True)
        raise SystemExit(
            f"{domain}: only {len(summary.saved)} of {n} successful demos in {summary.attempts} seeds; "
            f"last lines:\n{transcript.getvalue()[-2000:]}"
        )
    trajs = load_demos(staging, expected_domain=domain)  # validate what was written
    if final.exists():
        old = root / f".{domain}.old"
        shutil.rmtree(old, ignore_errors=True)
        final.rename(old)
        staging.rename(final)
        shutil.rmtree(old)
    else:
        staging.rename(final)
    lengths = [len(t) for t in trajs]
    return {
        "domain": domain,
        "count": n,
        "seeds": [t.meta.seed for t in trajs],
        "skipped": summary.discarded,
        "mean_length": float(np.mean(lengths)),
        "lengths": lengths,
        "bytes": sum(p.stat().st_size for p in final.glob("ep_*.npz")),
        "seconds": time.perf_counter() - start,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--domain", action="append", choices=list(COUNTS), help="default: all four")
    parser.add_argument("--out", type=Path, default=DEMOS_ROOT, help="demos root folder")
    args = parser.parse_args(argv)
    for domain in args.domain or list(COUNTS):
        s = record(domain, args.out)
        print(
            f"{s['domain']:<22} {s['count']:>2} demos  mean length {s['mean_length']:5.1f}  "
            f"lengths {s['lengths']}  seeds {s['seeds']}  skipped {s['skipped']} seeds  "
            f"{s['bytes'] / 1024:.0f} KiB  {s['seconds']:.1f} s",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
