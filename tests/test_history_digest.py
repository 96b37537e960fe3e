"""scripts/history_digest.py compare: equal recordings pass, any changed metric or episode fails and
is named, and timings are left out."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("history_digest", ROOT / "scripts/history_digest.py")
history_digest = importlib.util.module_from_spec(spec)
spec.loader.exec_module(history_digest)

RUN = [
    {"score": 0.5, "critic_loss": 12.25, "steps_per_second": 40.0},
    {"score": 1.0, "critic_loss": 9.5},
]


def write(path: Path, runs: dict) -> Path:
    path.write_text(json.dumps(runs))
    return path


def test_equal_recordings_pass_and_timings_do_not_count(tmp_path, capsys):
    slower = [dict(RUN[0], steps_per_second=20.0), RUN[1]]
    a = write(tmp_path / "a.json", {"d/td3/se": RUN})
    b = write(tmp_path / "b.json", {"d/td3/se": slower})
    assert history_digest.compare(a, b) == 0
    assert "d/td3/se: identical" in capsys.readouterr().out


def test_a_changed_last_bit_an_extra_episode_or_a_missing_run_fails(tmp_path, capsys):
    a = write(tmp_path / "a.json", {"d/td3/se": RUN, "d/td3/rlfd": RUN})
    nudged = [RUN[0], dict(RUN[1], critic_loss=float.__add__(9.5, 2**-49))]
    b = write(tmp_path / "b.json", {"d/td3/se": nudged, "d/td3/rlfd": [*RUN, RUN[1]]})
    c = write(tmp_path / "c.json", {"d/td3/se": RUN})
    assert history_digest.compare(a, b) == 1
    out = capsys.readouterr().out
    assert "d/td3/se: DIFFERS in critic_loss" in out and "d/td3/rlfd: DIFFERS in length" in out
    assert history_digest.compare(a, c) == 1
    assert "d/td3/rlfd: only in" in capsys.readouterr().out
