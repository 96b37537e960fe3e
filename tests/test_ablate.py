"""`serlfd ablate`: the grid as tracked runs, through the process pool and through Ray; idempotent."""

import pytest
from mlflow.tracking import MlflowClient

from serlfd_cli.errors import SerlfdError
from serlfd_cli.grid.ablate import ablate
from serlfd_cli.tracking import KIND_TAG, MLFLOW_PARENT_TAG, SEED_TAG, VARIANT_TAG

GRID = dict(
    domain="robot-push-simple",
    agent="td3",
    variants="rlfd,se",
    seeds="1,2",
    profile="smoke",
    overrides=("tracking.rerun_every=0",),
)


def tracked(results):
    client = MlflowClient(f"sqlite:///{results.resolve()}/mlflow.db")
    exp = client.get_experiment_by_name("robot-push-simple/td3")
    runs = client.search_runs([exp.experiment_id])
    seeds = [r for r in runs if r.data.tags.get(KIND_TAG) == "seed"]
    parents = [r for r in runs if r.data.tags.get(KIND_TAG) == "parent"]
    return client, seeds, parents


def check_complete(results, episodes=2):
    client, seeds, parents = tracked(results)
    assert len(parents) == 1
    cells = sorted((r.data.tags[VARIANT_TAG], int(r.data.tags[SEED_TAG])) for r in seeds)
    assert cells == [("rlfd", 1), ("rlfd", 2), ("se", 1), ("se", 2)]
    for run in seeds:
        assert run.info.status == "FINISHED"
        assert run.data.tags[MLFLOW_PARENT_TAG] == parents[0].info.run_id
        steps = [m.step for m in client.get_metric_history(run.info.run_id, "score")]
        assert sorted(steps) == list(range(1, episodes + 1))
    return {r.info.run_id for r in seeds}


@pytest.mark.parametrize("executor", ["process", "ray"])
def test_grid_complete_and_idempotent(tmp_path, executor):
    first = ablate(**GRID, results=tmp_path, workers=2, executor=executor)
    assert len(first["ran"]) == 4 and not first["skipped"]
    run_ids = check_complete(tmp_path)
    again = ablate(**GRID, results=tmp_path, workers=2, executor=executor)
    assert again["ran"] == [] and len(again["skipped"]) == 4
    assert check_complete(tmp_path) == run_ids
    assert again["parent_run_id"] == first["parent_run_id"]


def test_unfinished_run_is_resumed(tmp_path):
    ablate(**{**GRID, "variants": "rlfd", "seeds": "1"}, results=tmp_path, workers=1)
    client, seeds, _ = tracked(tmp_path)
    (run,) = seeds
    client.set_terminated(
        run.info.run_id, "KILLED"
    )  # as if the machine went down after the last episode
    out = ablate(**{**GRID, "variants": "rlfd", "seeds": "1"}, results=tmp_path, workers=1)
    assert len(out["ran"]) == 1 and out["jobs"][0]["resume"] is not None
    _, seeds, _ = tracked(tmp_path)
    assert [r.info.run_id for r in seeds] == [run.info.run_id]
    assert seeds[0].info.status == "FINISHED"


def test_bad_grid_arguments(tmp_path):
    with pytest.raises(SerlfdError, match="unknown variant"):
        ablate(**{**GRID, "variants": "rlfd,bogus"}, results=tmp_path)
    with pytest.raises(SerlfdError, match="seeds"):
        ablate(**{**GRID, "seeds": "1,x"}, results=tmp_path)
