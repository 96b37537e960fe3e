"""Issue 40, the rest: `serlfd prune` frees finished runs' checkpoints and never touches a run in
progress; `study merge` and `study report` take a ledger entry as data from someone else; a
password is masked whatever it holds; `sync` forwards only the tags serlfd writes."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess

import pytest
from terminal_session import CLI

from serlfd_cli.tracking import mask_secrets, masked_uri


def serlfd(*args, **kwargs):
    return subprocess.run(
        [*CLI, *map(str, args)], capture_output=True, text=True, timeout=600, **kwargs
    )


def test_prune_frees_finished_runs_and_keeps_a_run_in_progress(tmp_path, smoke_train):
    results = tmp_path / "results"
    tracked = [a for a in smoke_train if a != "--no-track"]
    for seed in (1, 2):
        out = serlfd(
            *tracked, "--domain", "robot-push-simple", "--seed", seed, "--results", results
        )
        assert out.returncode == 0, out.stderr
    done, unfinished = sorted((results / "runs").iterdir())
    from mlflow import MlflowClient

    run_id = json.loads((unfinished / "run.json").read_text())["run_id"]
    MlflowClient(f"sqlite:///{results}/mlflow.db").set_terminated(run_id, "KILLED")  # resumable
    before = {p.name: p.stat().st_size for p in unfinished.iterdir()}
    out = serlfd("prune", "--results", results, "--dry-run")
    assert out.returncode == 0, out.stderr
    assert f"would free {done}: checkpoint.pt" in out.stdout
    assert f"kept {unfinished}: not finished (its run is KILLED)" in out.stdout
    assert (done / "checkpoint.pt").is_file()  # a dry run removes nothing
    out = serlfd("prune", "--results", results)
    assert out.returncode == 0 and "freed" in out.stdout
    assert not (done / "checkpoint.pt").exists() and (done / "weights.pt").is_file()
    assert {p.name: p.stat().st_size for p in unfinished.iterdir()} == before


@pytest.fixture
def incoming(tmp_path):
    """A copy of a committed ledger entry of claim4-baseline-form, as another machine's."""
    from serlfd_cli.studies.ledger import stem
    from serlfd_cli.studies.run import ledger_for
    from serlfd_cli.studies.schema import load_study, study_path

    study = load_study(study_path("claim4-baseline-form"))
    ledger = ledger_for(study, "results")
    cell = sorted(ledger.entries())[0]
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    for suffix in (".json", ".csv.gz"):
        shutil.copy(ledger.folder / f"{stem(cell)}{suffix}", theirs)
    return theirs, stem(cell)


def _rewrite(folder, name, **fields):
    path = folder / f"{name}.json"
    entry = json.loads(path.read_text())
    entry.update(fields)
    path.write_text(json.dumps(entry))


@pytest.mark.parametrize(
    "fields, says",
    [
        ({"arm": "x/../../../elsewhere/ESCAPED"}, "arm"),
        ({"arm": "not-an-arm"}, "has no arm"),
        ({"seed": "777"}, "seed"),
        ({"seed": 10**3999}, "seed"),  # 4,000 digits
        ({"seed": float("nan")}, "seed"),
        ({"panel": "../x/td3"}, "panel"),
    ],
)
def test_merge_refuses_an_entry_whose_fields_do_not_fit(tmp_path, incoming, fields, says):
    theirs, name = incoming
    _rewrite(theirs, name, **fields)
    results = tmp_path / "results"
    out = serlfd("study", "merge", "claim4-baseline-form", theirs, "--results", results)
    assert out.returncode == 2 and says in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert not results.exists() or not list(results.rglob("*.json"))  # nothing written


def test_merge_refuses_a_second_entry_of_one_cell_and_a_nan_score(tmp_path, incoming):
    theirs, name = incoming
    shutil.copy(theirs / f"{name}.json", theirs / "copy.json")
    results = tmp_path / "results"
    out = serlfd("study", "merge", "claim4-baseline-form", theirs, "--results", results)
    assert out.returncode == 2 and "named after its cell" in out.stderr
    (theirs / "copy.json").unlink()
    import gzip

    data = gzip.decompress((theirs / f"{name}.csv.gz").read_bytes()).decode().splitlines()
    header = data[0].split(",")
    row = data[1].split(",")
    row[header.index("score")] = "nan"
    data[1] = ",".join(row)
    raw = gzip.compress(("\n".join(data) + "\n").encode(), mtime=0)
    (theirs / f"{name}.csv.gz").write_bytes(raw)
    _rewrite(theirs, name, history_sha256=hashlib.sha256(raw).hexdigest())
    out = serlfd("study", "merge", "claim4-baseline-form", theirs, "--results", results)
    assert out.returncode == 2 and "NaN" in out.stderr and "score" in out.stderr


@pytest.mark.parametrize("password", ["it's", "a b", 'q"x', "l<t", "b`t", "p@ss:wd"])
def test_a_password_is_masked_whatever_it_holds(password):
    uri = f"http://alice:{password}@host:5000"
    shown = masked_uri(uri)
    assert password not in shown and shown == "http://alice:***@host:5000"
    assert password not in mask_secrets(f"cannot reach {uri}: refused")


def test_sync_forwards_only_serlfds_own_tags(tmp_path):
    from mlflow import MlflowClient

    from serlfd_cli.tracking.mlflow import send_record
    from serlfd_cli.tracking.spool import PermanentError

    client = MlflowClient(f"sqlite:///{tmp_path}/m.db")
    run_id = client.create_run(client.create_experiment("x")).info.run_id
    folder = tmp_path / "run"
    folder.mkdir()
    for tags in ([["serlfd.run_dir", "/etc"]], [["mlflow.user", "root"]], [["evil", "1"]]):
        with pytest.raises(PermanentError):
            send_record(client, {"op": "tags", "run": run_id, "t": tags}, folder=folder)
    send_record(
        client,
        {"op": "tags", "run": run_id, "t": [["serlfd.run_dir", str(folder)], ["serlfd.seed", "3"]]},
        folder=folder,
    )
    tags = client.get_run(run_id).data.tags
    assert tags["serlfd.run_dir"] == str(folder) and "evil" not in tags
