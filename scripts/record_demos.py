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

The folder it replaces is kept under a new dated name (``demos/.<domain>.old-<time>``): no
earlier folder is deleted, whatever it holds. ``demos/<domain>`` is also where ``serlfd collect``
saves with ``--into-shipped``, so the folder is replaced only when it holds nothing but what this
script writes: episode files that say
``collected_by: "scripted-keys"``. Anything else there (a person's episodes, any other file or
folder) stops the script with one line naming it, before any recording, and nothing is deleted;
record elsewhere with ``--out``, or move those files first.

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

from serlfd_cli.demos.collector import Collector, ScriptedKeys
from serlfd_cli.demos.format import DEMOS_ROOT, load_demos, load_trajectory
from serlfd_cli.envs import DOMAINS, make_env
from serlfd_cli.errors import SerlfdError

COUNTS = {name: spec.paper_demos for name, spec in DOMAINS.items() if spec.paper_demos}
LAYOUT = "blue_on_L1"
MAX_ATTEMPTS_PER_DEMO = 10
WRITTEN_BY = "scripted-keys"  # what the files this script writes say: collected_by


def foreign(folder: Path, domain: str) -> list[Path]:
    """What ``folder`` holds that this script did not write: any file or folder other than an
    ``ep_NNN.npz`` of ``domain`` whose meta says ``collected_by: "scripted-keys"`` (an
    unreadable one counts as foreign too). Empty when the folder may be replaced."""
    if not folder.exists() and not folder.is_symlink():
        return []
    if folder.is_symlink() or not folder.is_dir():
        return [folder]
    found = []
    for path in sorted(folder.iterdir()):
        if path.is_symlink() or not path.is_file() or not path.name.startswith("ep_"):
            found.append(path)
            continue
        try:
            traj = load_trajectory(path, expected_domain=domain)
        except SerlfdError:
            found.append(path)
            continue
        if traj.meta.collected_by != WRITTEN_BY:
            found.append(path)
    return found


def refuse_foreign(folder: Path, domain: str) -> None:
    """SystemExit with one line when ``folder`` holds files this script did not write."""
    found = foreign(folder, domain)
    if found:
        more = f" and {len(found) - 1} more" if len(found) > 1 else ""
        raise SystemExit(
            f"{folder}: holds {found[0].name}{more}, which record_demos.py did not write (a "
            f"person's demonstrations?); nothing was changed: record elsewhere with --out, or "
            "move them first"
        )


def kept_name(root: Path, domain: str) -> Path:
    """A new dated name for the folder being replaced: ``.<domain>.old-<UTC time>[-n]``; a name
    that exists (an earlier folder, a person's) is never reused."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    for n in range(1000):
        candidate = root / f".{domain}.old-{stamp}{f'-{n}' if n else ''}"
        if not candidate.exists() and not candidate.is_symlink():
            return candidate
    raise SystemExit(f"{root}: no free name for the earlier demos of {domain}")


def record(domain: str, root: Path, first_seed: int = 0) -> dict:
    n = COUNTS[domain]
    final = root / domain
    refuse_foreign(final, domain)  # before anything is recorded or moved
    staging = root / f".{domain}.recording"
    refuse_foreign(staging, domain)  # a leftover of this script's, or refused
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
        refuse_foreign(final, domain)  # (again: a collect session may have saved meanwhile)
        old = kept_name(root, domain)
        final.rename(old)  # the earlier demos stay, under a dated name; nothing is deleted
        staging.rename(final)
        late = foreign(old, domain)
        print(
            f"{final}: the earlier demos are kept in {old}"
            + (
                f" (it holds {', '.join(p.name for p in late)}, which record_demos.py did not write)"
                if late
                else ""
            ),
            file=sys.stderr,
        )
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
