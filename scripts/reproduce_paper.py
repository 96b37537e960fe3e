"""`make reproduce-paper`: the paper's claims as studies (``serlfd_cli.studies.paper``)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from serlfd_cli.studies.paper import PROFILES, reproduce
from serlfd_cli.studies.paper import __doc__ as PROFILES_DOC


def main() -> None:
    parser = argparse.ArgumentParser(
        description=PROFILES_DOC, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--profile", default=os.environ.get("PROFILE", "quick"), choices=PROFILES)
    parser.add_argument("--results", type=Path, default=Path(os.environ.get("RESULTS", "results")))
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument(
        "--report-only", action="store_true", help="rebuild every study's page, train nothing"
    )
    args = parser.parse_args()
    reproduce(
        args.profile,
        args.results,
        args.workers,
        say=lambda t: print(t, flush=True),
        report_only=args.report_only,
    )


if __name__ == "__main__":
    from serlfd_cli.errors import SerlfdError
    from serlfd_cli.grid.signals import GridInterrupted

    try:
        main()
    except GridInterrupted as stop:  # one line: what ran, what finished, how to resume
        print(stop.line(), file=sys.stderr, flush=True)
        sys.exit(stop.exit_code)
    except SerlfdError as err:
        print(f"error: {err.line()}", file=sys.stderr, flush=True)
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        print("interrupted; resume with: make reproduce-paper", file=sys.stderr, flush=True)
        sys.exit(130)
