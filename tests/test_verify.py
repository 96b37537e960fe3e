"""Numerics and checkable ledgers (issue 38), through the real CLI: a ledger entry names its
machine, `serlfd study verify` reruns it bit for bit and names the first value that moved, and
portable numerics refuse what they cannot promise."""

from __future__ import annotations

import gzip
import hashlib
import io
import json
import os

import numpy as np
import pandas as pd
import pytest

from serlfd_cli.system import numerics

STEM = "robot-push-simple__td3__se-rfree__seed777"


@pytest.fixture(scope="module")
def smoke_ledger(tmp_path_factory):
    """One smoke run (se-rfree, seed 777) trained by `study run` into a fresh results folder."""
    import subprocess

    from conftest import SERLFD

    results = tmp_path_factory.mktemp("results")
    out = subprocess.run(
        [
            *SERLFD,
            "study",
            "run",
            "smoke",
            "--results",
            results,
            "--arms",
            "se-rfree",
            "--seeds",
            "777",
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    return results


def test_a_ledger_entry_records_its_machine_and_an_exact_history(smoke_ledger, serlfd):
    ledger = smoke_ledger / "smoke" / "ledger"
    entry = json.loads((ledger / f"{STEM}.json").read_text())
    machine = entry["machine"]
    assert machine["numerics"] == "portable" and machine["threads"] == 1
    assert machine["cpu_model"] == numerics.cpu_model()[1]
    assert "avx2" in machine["isa"] and machine["settings"]["MKL_CBWR"] == "AVX2,STRICT"
    assert set(machine["versions"]) >= {"python", "torch", "mkl", "numpy", "numba", "pybullet"}
    assert entry["history_format"] == "exact"
    history = pd.read_csv(ledger / f"{STEM}.csv.gz")
    assert {"critic_loss", "actor_loss", "length", "env_steps"} <= set(history.columns)
    out = serlfd("study", "status", "smoke", "--results", smoke_ledger)
    assert out.returncode == 0
    assert f"ran on {numerics.summary(machine)}: 1 run" in out.stdout


def _shift_one_ulp(ledger, column: str, episode: int) -> tuple[str, str]:
    """Move one history value by one ulp (rewriting the entry's SHA): (old text, new text)."""
    path = ledger / f"{STEM}.csv.gz"
    frame = pd.read_csv(io.BytesIO(path.read_bytes()), compression="gzip", dtype=str)
    row = frame.index[frame.episode == str(episode)][0]
    old = frame.at[row, column]
    new = repr(float(np.nextafter(float(old), np.inf)))
    frame.at[row, column] = new
    buffer = io.BytesIO()
    with gzip.GzipFile(fileobj=buffer, mode="wb", mtime=0, filename="") as gz:
        gz.write(frame.to_csv(index=False, lineterminator="\n").encode())
    path.write_bytes(buffer.getvalue())
    entry_path = ledger / f"{STEM}.json"
    entry = json.loads(entry_path.read_text())
    entry["history_sha256"] = hashlib.sha256(buffer.getvalue()).hexdigest()
    entry_path.write_text(json.dumps(entry))
    return old, new


def test_verify_says_identical_and_a_one_ulp_change_is_named(smoke_ledger, serlfd, tmp_path):
    import shutil

    results = tmp_path / "results"
    shutil.copytree(smoke_ledger, results, ignore=shutil.ignore_patterns("mlflow.db*", "runs"))
    ledger = results / "smoke" / "ledger"
    before = {p.name: p.read_bytes() for p in ledger.iterdir()}
    out = serlfd("study", "verify", "smoke", "--results", results, "--episodes", "all")
    assert out.returncode == 0, out.stderr
    assert "robot-push-simple/td3 se-rfree seed 777: identical through episode 2" in out.stdout
    assert {p.name: p.read_bytes() for p in ledger.iterdir()} == before  # nothing written

    old, new = _shift_one_ulp(ledger, "critic_loss", 2)
    out = serlfd("study", "verify", "smoke", "--results", results, "--episodes", "all")
    assert out.returncode == 1
    assert f"differs from episode 2: critic_loss, {new} vs {old}" in out.stdout
    assert "0 of 1 runs identical" in out.stdout


def test_verify_refuses_a_bad_episode_count(serlfd):
    out = serlfd("study", "verify", "smoke", "--episodes", "none")
    assert out.returncode == 2 and "--episodes" in out.stderr and len(out.stderr.splitlines()) == 1


def test_portable_numerics_refuse_a_cpu_without_avx2_and_bf16(serlfd, smoke_train):
    env = dict(os.environ, SERLFD_CPU_FLAGS="sse2 sse4_2")
    out = serlfd(*smoke_train, "--domain", "robot-push-simple", env=env)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1
    assert "AVX2 and FMA" in out.stderr and "--numerics native" in out.stderr
    env = dict(os.environ, SERLFD_CPU_FLAGS="avx2 fma amx_bf16")
    out = serlfd(*smoke_train, "--domain", "robot-push-simple", "--set", "train.precision=bf16",
                 env=env)  # fmt: skip
    assert out.returncode == 2 and "train.precision" in out.stderr
    assert "--numerics native" in out.stderr


def test_the_numerics_flag_starts_the_command_in_that_mode(serlfd, smoke_train, tmp_path):
    out = serlfd("--numerics", "bogus", "study", "list")
    assert out.returncode == 2 and "unknown numerics mode 'bogus'" in out.stderr
    args = [*smoke_train, "--domain", "robot-push-simple", "--results", tmp_path]
    args += ["--set", "train.episodes=1"]
    out = serlfd("--numerics", "native", *args)
    assert out.returncode == 0, out.stderr
    assert "native numerics" in " ".join(out.stderr.splitlines()[:2])  # (the banner may wrap)


def test_native_mode_takes_out_what_a_portable_parent_set():
    env = dict(os.environ)
    env[numerics.MODE_ENV] = "portable"
    numerics.apply(env)
    assert env["MKL_CBWR"] == "AVX2,STRICT" and numerics.SET_ENV in env
    env[numerics.MODE_ENV] = "native"
    numerics.apply(env)
    assert "MKL_CBWR" not in env and "ATEN_CPU_CAPABILITY" not in env
    mine = {numerics.MODE_ENV: "native", "MKL_CBWR": "AVX2"}  # a user's own setting stays
    numerics.apply(mine)
    assert mine["MKL_CBWR"] == "AVX2"


def test_machine_records_say_what_differs():
    a = {"cpu_model": "AMD EPYC", "isa": ["avx2", "fma"], "versions": {"torch": "2.13.0"}}
    b = {
        "cpu_model": "Intel Xeon",
        "isa": ["avx2", "fma", "avx512f"],
        "versions": {"torch": "2.13.0"},
    }
    assert numerics.differences(a, b) == [
        "cpu_model: AMD EPYC -> Intel Xeon",
        'isa: ["avx2", "fma"] -> ["avx2", "fma", "avx512f"]',
    ]
    assert numerics.summary(None) == "machine not recorded (native mode)"


def test_verify_reruns_one_tracked_run_folder(serlfd, smoke_train, tmp_path):
    args = [a for a in smoke_train if a != "--no-track"]
    out = serlfd(*args, "--domain", "robot-push-simple", "--results", tmp_path)
    assert out.returncode == 0, out.stderr
    (run_dir,) = (tmp_path / "runs").iterdir()
    out = serlfd("verify", run_dir, "--results", tmp_path, "--episodes", "all")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "robot-push-simple/td3 se seed 777: identical through episode 2"


def _screen(args: list, cwd) -> list[str]:
    """``serlfd ARGS`` on an 80 x 24 pseudo-terminal, run to its end: its last screen."""
    from terminal_session import CLI, PtySession

    session = PtySession([*CLI, *map(str, args)], cwd, columns=80, lines=24)
    try:
        assert session.wait() == 0, session.tail()
    finally:
        session.kill()
    print("\n" + "\n".join(session.display()))
    return session.display()


def test_study_list_and_status_read_whole_at_80_by_24(smoke_ledger, tmp_path):
    listing = _screen(["study", "list", "--results", smoke_ledger], tmp_path)
    assert all(len(line) <= 80 for line in listing)
    flat = "".join(line.strip() for line in listing)  # a long folder wraps; it is never cut
    assert str(smoke_ledger).replace(" ", "") in flat.replace(" ", "")
    assert "…" not in "".join(listing)
    status = _screen(["study", "status", "smoke", "--results", smoke_ledger], tmp_path)
    assert all(len(line) <= 80 for line in status)
    assert "…" not in "".join(status)
    text = " ".join(status)
    assert "se-rfree" in text and "ran on " in text
    assert str(smoke_ledger).replace(" ", "") in "".join(x.strip() for x in status).replace(" ", "")
