"""scripts/bench.py --tiny runs end to end and writes every section (no timing assertions)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ("sb3", "floor", "se_td3", "se_sac", "se_td3_late", "env", "tracking", "memory")


@pytest.mark.slow
def test_bench_tiny_writes_every_section(tmp_path):
    out = tmp_path / "bench.json"
    env = {**os.environ, "MLFLOW_TRACKING_URI": ""}  # the bench passes its own temp SQLite store
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "bench.py"), "--tiny", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads(out.read_text())
    assert report["tiny"] is True
    assert set(SECTIONS) <= set(report["sections"]), sorted(report["sections"])
    for key in ("machine", "git", "settings"):
        assert key in report
    assert report["machine"]["torch_threads"] == 1
    assert report["machine"]["flush_denormal"] is True
    sb3_installed = importlib.util.find_spec("stable_baselines3") is not None
    for key in SECTIONS:
        section = report["sections"][key]
        assert {"ratio", "target", "passed", "skipped"} <= set(section), key
        assert section["compares"], key  # every line says what it compares, in words
        if key == "sb3" and not sb3_installed:
            assert section["skipped"] and "not installed" in section["skipped"]
            assert "SKIPPED" in proc.stdout
        else:
            assert section["skipped"] is None, key
            assert section["ratio"] is not None and section["ratio"] > 0, key
    assert "PASS" in proc.stdout or "FAIL" in proc.stdout
    bf16 = report["bf16"]  # fp32 against bf16: a robot case and Pacman, each with its ratio
    assert [r["case"] for r in bf16] == ["TD3fD", "SQLfD+SE on Pacman"]
    from serlfd_cli.algorithm.precision import BF16_CPU_FLAGS, cpu_flags

    if set(BF16_CPU_FLAGS) & cpu_flags():
        assert all(r["steps_per_s_ratio"] > 0 for r in bf16)
        assert "env steps per second of fp32" in proc.stdout
    else:  # emulated bf16 is not timed: the line says why
        assert all(
            r["steps_per_s_ratio"] is None and "no bfloat16 units" in r["skipped"] for r in bf16
        )
        assert "SKIPPED: this CPU has no bfloat16 units" in proc.stdout
    # the tracking cost at the recipe's rerun_every has the verdict, the one at --rerun-every is shown
    informative = [k for k in report["sections"] if k.startswith("tracking_every")]
    assert informative and report["sections"][informative[0]]["passed"] is None


@pytest.mark.parametrize("arm_name, td3fd", [("FloorArm", False), ("UpdateFloorArm", True)])
def test_update_matmul_work_counts_what_torch_counts(arm_name, td3fd):
    """The floor section's matmul accounting against torch's FLOP counter on the arm's own update
    (two updates: one with the actor step, one without)."""
    from torch.utils.flop_counter import FlopCounterMode

    from serlfd_cli.bench import floor
    from serlfd_cli.bench.settings import Settings

    s = Settings(steps=1, reps=1, tiny=True, rerun_every=0, capacity=1000, demos=ROOT / "demos")
    arm = getattr(floor, arm_name)(s)
    arm._prepare()
    try:
        arm._update()
        arm._update()  # past Adam's first step
        with FlopCounterMode(display=False) as counter:
            arm._update()
            arm._update()
        obs_dim = arm.env.observation_space.shape[0]
        act_dim = arm.env.action_space.shape[0]
        hidden, batch = arm.extra["hidden"], arm.extra["batch_size"]
        counted = counter.get_total_flops() / 2 / 2  # two updates; a multiply-add is 2 flops
        assert counted == floor.update_matmul_work(obs_dim, act_dim, hidden, batch, td3fd)
    finally:
        arm.close()


def test_every_line_says_what_it_compares_and_sums_of_arms_are_floors():
    from serlfd_cli.bench.arms import Arm, sum_ratio
    from serlfd_cli.bench.checks import (
        FLOOR_TARGET,
        SB3_TARGET,
        SE_LATE_TARGET,
        TRACKING_TARGET,
        Check,
    )

    # issue 26's re-based targets
    assert (SB3_TARGET, FLOOR_TARGET, SE_LATE_TARGET, TRACKING_TARGET) == (1.10, 1.10, 1.05, 1.03)
    check = Check("x", "2 ours vs floor", 1.2, 1.1, "max", "detail", {}, compares="a over b")
    lines = check.line().splitlines()
    assert "FAIL" in lines[0] and lines[1] == "    a over b"
    assert check.as_json()["compares"] == "a over b"

    def arm(*per_step):
        a = Arm()
        a.rounds = [(10, 10 * t, 10 * t) for t in per_step]
        return a

    ours, sb3, fu, fl = arm(12, 13), arm(13, 14), arm(10.5, 11), arm(9.5, 10)
    # ours over SB3 plus the extra math (fu - fl): 12 / 14 and 13 / 15, median of the two
    expected = (12 / 14 + 13 / 15) / 2
    assert abs(sum_ratio(ours, [(1, sb3), (1, fu), (-1, fl)]) - expected) < 1e-12
