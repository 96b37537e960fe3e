"""How many examples the property tests try: a few in CI, as many as asked under ``make fuzz``.

``examples(n)`` is ``n`` unless ``$SERLFD_FUZZ_EXAMPLES`` sets the number for every property test
(``make fuzz`` sets it). ``tried(target)`` counts one example of a target (recipes, demo files,
command lines, tracking URIs) as its test body runs; ``conftest.py`` prints the counts and the
outcome at the end of the session.
"""

from __future__ import annotations

import collections
import os

FUZZ_ENV = "SERLFD_FUZZ_EXAMPLES"
TRIED: collections.Counter[str] = collections.Counter()


def examples(ci: int) -> int:
    """Examples per property test: ``ci``, or ``$SERLFD_FUZZ_EXAMPLES`` when set."""
    raw = os.environ.get(FUZZ_ENV, "").strip()
    if not raw:
        return ci
    try:
        wanted = int(raw)
    except ValueError:
        raise SystemExit(f"error: field '{FUZZ_ENV}': not a whole number: {raw!r}") from None
    if wanted < 1:
        raise SystemExit(f"error: field '{FUZZ_ENV}': must be at least 1, got {wanted}")
    return wanted


def tried(target: str) -> None:
    TRIED[target] += 1
