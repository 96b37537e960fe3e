"""Which numerics knob moves which bits on this CPU: the table of ``results/numerics/README.md``.

Each setting runs the same short seeds in a fresh process (a knob is read when its library
loads): native mode with one knob of portable mode set alone, then portable mode whole. Every
logged value of every episode (wall-clock ones aside) is compared bit for bit with the native run
and with the portable one. The robot seed exercises MKL's GEMMs and torch's own kernels, the Pacman
seed oneDNN's convolutions too. Appends this machine's rows to the table (``--write``) or prints
them.

    .venv/bin/python scripts/numerics_table.py [--write results/numerics/README.md]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from serlfd_cli.system import numerics  # noqa: E402

RUNS = {
    "robot": (
        "robot-push-simple",
        "td3",
        "se-rfree",
        ["train.episodes=6", "train.max_episode_steps=30"],
    ),
    "pacman": ("pacman", "sql", "se", ["train.episodes=3"]),
}
WALL_CLOCK = ("steps_per_second", "seconds")

CHILD = """
import json, sys
import serlfd_cli
from serlfd_cli.system import numerics
numerics.check()
import torch
torch.set_num_threads(1)
torch.set_flush_denormal(True)
from serlfd_cli.grid.train import train
from serlfd_cli.recipes import load_recipe, recipe_path
from serlfd_cli.variants import get_variant
domain, agent, variant, overrides, folder = json.loads(sys.argv[1])
recipe = load_recipe(recipe_path(domain, agent), profile="smoke", overrides=overrides)
rows = []
train(recipe, get_variant(variant), 5, folder, progress=lambda ep, m: rows.append(dict(m)))
print(json.dumps({"rows": rows, "capability": torch.backends.cpu.get_cpu_capability()}))
"""


def history(env: dict[str, str], run: str) -> dict:
    domain, agent, variant, overrides = RUNS[run]
    with tempfile.TemporaryDirectory() as folder:
        out = subprocess.run(
            [sys.executable, "-c", CHILD, json.dumps([domain, agent, variant, overrides, folder])],
            env=env,
            capture_output=True,
            text=True,
            cwd=ROOT,
            check=False,
        )
    if out.returncode != 0:
        raise SystemExit(f"{run} under {env.get(numerics.MODE_ENV)}: {out.stderr.strip()[-400:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def first_difference(a: list[dict], b: list[dict]) -> str:
    """``identical`` or where the histories part, as ``ep k, metric (8th digit)``."""
    values = 0
    for ep, (ra, rb) in enumerate(zip(a, b, strict=True), 1):
        for key in sorted(set(ra) | set(rb)):
            if any(w in key for w in WALL_CLOCK):
                continue
            values += 1
            x, y = ra.get(key), rb.get(key)
            if x != y and not (x != x and y != y):  # NaN equals NaN here
                return f"ep {ep}, {key} ({_digit(x, y)})"
    return f"identical ({values} values)"


def _digit(x, y) -> str:
    if not isinstance(x, float) or not isinstance(y, float) or x == 0:
        return f"{x} vs {y}"
    rel = abs(x - y) / abs(x)
    for digit in range(1, 17):
        if rel >= 10.0 ** (-digit):
            return f"digit {digit}"
    return "last bit"


def settings() -> list[tuple[str, dict[str, str]]]:
    base = {k: v for k, v in os.environ.items() if k not in numerics.PORTABLE}
    base.pop(numerics.SET_ENV, None)
    native = base | {numerics.MODE_ENV: "native"}
    rows = [("native (the libraries' own choice)", native)]
    rows += [(f"native + {k}={v} alone", native | {k: v}) for k, v in numerics.PORTABLE.items()]
    rows.append(("portable (all of them)", base | {numerics.MODE_ENV: "portable"}))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", type=Path, help="append this machine's rows to this page")
    args = parser.parse_args()
    vendor, model = numerics.cpu_model()
    flags = " ".join(f for f in numerics.RECORDED_FLAGS if f in numerics.cpu_flags())
    results = {name: {run: history(env, run) for run in RUNS} for name, env in settings()}
    native, portable = results[settings()[0][0]], results["portable (all of them)"]
    lines = [
        f"### {model} ({vendor}; {flags}), {datetime.date.today().isoformat()}",
        "",
        "| setting | torch capability | robot seed vs native | robot vs portable "
        "| Pacman seed vs native | Pacman vs portable |",
        "|---|---|---|---|---|---|",
    ]
    for name, got in results.items():
        cells = [
            first_difference(got[run]["rows"], ref[run]["rows"])
            for run in RUNS
            for ref in (native, portable)
        ]
        lines.append(f"| {name} | {got['robot']['capability']} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.write:
        with open(args.write, "a", encoding="utf-8") as page:
            page.write("\n" + text)


if __name__ == "__main__":
    main()
