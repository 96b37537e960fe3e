"""Tracked runs: the MLflow store, the Rerun recording, checkpoints, kill -9 and resume."""

import json
import os
import signal
import subprocess
import time

import pytest
from mlflow.tracking import MlflowClient

from serlfd_cli.envs import DOMAINS
from serlfd_cli.errors import SerlfdError
from serlfd_cli.grid.checkpoints import CHECKPOINT, PREVIOUS_CHECKPOINT, load_checkpoint
from serlfd_cli.grid.train import train
from serlfd_cli.recipes import load_recipe, recipe_path
from serlfd_cli.tracking import RERUN_PATH_TAG, RUN_DIR_TAG
from serlfd_cli.tracking.mlflow import MlflowTracker
from serlfd_cli.tracking.rerun import read_recording
from serlfd_cli.variants import get_variant

# Long enough that the kill lands mid-run on a fast CPU too (14 episodes ran out before the first
# poll saw 5 on an AVX-512 EPYC): a smoke episode takes 0.05 to 0.2 s.
EPISODES = 60
LONG = [
    f"train.episodes={EPISODES}",
    "tracking.checkpoint_every=2",
    "tracking.log_every=1",
    "tracking.rerun_every=0",
]


def history(client, run_id, key="score"):
    return [
        (m.step, m.value)
        for m in sorted(client.get_metric_history(run_id, key), key=lambda m: m.step)
    ]


def test_tracked_smoke_run(tmp_path):
    recipe = load_recipe(
        recipe_path("robot-push-simple", "td3"), profile="smoke", overrides=["train.episodes=4"]
    )
    tracker = MlflowTracker(results=tmp_path)
    run_dir = tmp_path / "runs" / "one"
    train(recipe, get_variant("se"), seed=4, run_dir=run_dir, profile="smoke", tracker=tracker)
    assert tracker.tracking_uri == f"sqlite:///{tmp_path.resolve()}/mlflow.db"
    client = MlflowClient(tracker.tracking_uri)
    (run,) = client.search_runs(
        [client.get_experiment_by_name("robot-push-simple/td3").experiment_id]
    )
    assert run.info.status == "FINISHED"
    for key in ("score", "score_100", "success", "length", "critic_loss", "se_loss"):
        assert [s for s, _ in history(client, run.info.run_id, key)] == [1, 2, 3, 4], key
    assert any(k.startswith("se_u/") for k in run.data.metrics)
    assert run.data.params["train.batch_size"] == "16"
    assert run.data.tags["serlfd.variant"] == "se" and run.data.tags["serlfd.seed"] == "4"
    assert run.data.tags[RUN_DIR_TAG] == str(run_dir.resolve())
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"recipe.yaml", "checkpoints", "explain"} <= artifacts
    assert [a.path for a in client.list_artifacts(run.info.run_id, "explain")] == [
        "explain/episode_2.npz",
        "explain/episode_4.npz",
        "explain/swapped_4.npz",  # the closing greedy episode in the demos' unseen layout
    ]

    recording = read_recording(run.data.tags[RERUN_PATH_TAG])
    names = DOMAINS["robot-push-simple"].predicate_names
    expected = (
        {"camera", "utilities/bar", "reward/env", "reward/shaped"}
        | {f"predicates/{n}" for n in names}
        | {f"utilities/{n}" for n in names}
    )
    assert expected <= set(recording.entity_paths)
    # the SE-Net's diagnostics, one point per episode on the episode timeline
    assert recording.rows["diagnostics/se_explanation_accuracy"] == 4
    assert recording.rows["diagnostics/one_object_rate_100"] == 4
    lengths = dict(history(client, run.info.run_id, "length"))
    assert (
        recording.rows["camera"] == lengths[2] + 1 + lengths[4] + 1
    )  # every state of episodes 2 and 4
    assert (
        recording.rows["camera"]
        == recording.rows["predicates/is_block_pushed"]
        == recording.rows["utilities/bar"]
    )


def test_kill_and_resume_equals_uninterrupted(tmp_path, serlfd_command):
    killed = tmp_path / "killed"
    env = {**os.environ, "MLFLOW_TRACKING_URI": ""}
    args = serlfd_command + [
        "train",
        "--domain",
        "robot-push-simple",
        "--agent",
        "td3",
        "--variant",
        "se",
        "--seed",
        "21",
        "--profile",
        "smoke",
        "--threads",
        "1",
        "--results",
        str(killed),
    ]
    for override in LONG:
        args += ["--set", override]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    uri = f"sqlite:///{killed.resolve()}/mlflow.db"
    deadline = time.time() + 240
    run_id = None
    while time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)
        if not (killed / "mlflow.db").exists():  # a bare MlflowClient would create it, racing
            continue
        try:
            runs = MlflowClient(uri).search_runs(
                [e.experiment_id for e in MlflowClient(uri).search_experiments()]
            )
        except Exception:  # store not created yet
            continue
        if runs and len(history(MlflowClient(uri), runs[0].info.run_id)) >= 5:
            run_id = runs[0].info.run_id
            proc.send_signal(signal.SIGKILL)
            break
    proc.wait(timeout=30)
    assert run_id is not None, proc.stderr.read().decode()[-2000:]
    client = MlflowClient(uri)
    before = history(client, run_id)
    assert 5 <= len(before) < EPISODES, "the kill must land mid-run"

    resumed = subprocess.run(
        serlfd_command + ["train", "--resume", run_id, "--results", str(killed), "--threads", "1"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert resumed.returncode == 0, resumed.stderr
    after = history(client, run_id)
    assert [s for s, _ in after] == list(range(1, EPISODES + 1)), "no gaps, no duplicate steps"
    assert after[: len(before)] == before
    assert client.get_run(run_id).info.status == "FINISHED"

    recipe = load_recipe(recipe_path("robot-push-simple", "td3"), profile="smoke", overrides=LONG)
    reference = MlflowTracker(results=tmp_path / "reference")
    train(
        recipe,
        get_variant("se"),
        seed=21,
        run_dir=tmp_path / "reference" / "run",
        profile="smoke",
        tracker=reference,
    )
    ref_client = MlflowClient(reference.tracking_uri)
    (ref_run,) = ref_client.search_runs(
        [ref_client.get_experiment_by_name("robot-push-simple/td3").experiment_id]
    )
    for key in ("score", "critic_loss", "se_loss"):
        assert history(client, run_id, key) == history(ref_client, ref_run.info.run_id, key), key


def test_a_resumed_robot_run_equals_an_uninterrupted_one_past_pybullet_history():
    """A resume rebuilds the env from scratch; an uninterrupted run's env has every earlier episode
    behind it. A reset (``restoreState`` plus the far-away move of the objects in
    ``PyBulletSim.restore_state``) leaves the robot's contact manifolds, whose order depends on
    the earlier episodes, so a fresh env differs: measured 2026-12-24 at the smoke profile,
    resumed after episode 10 without the world in the checkpoint, seeds 24 (this test's) and 25
    left the uninterrupted run at episode 11 and seed 21 at 249, by 1e-7 in the score. The
    checkpoint now carries the world as a ``saveBullet`` file (manifolds included), and the
    resumed run steps on exactly."""
    import torch
    from conftest import resumed_beside

    torch.set_flush_denormal(True)  # as the CLI runs (grid/runner.py)
    try:
        uninterrupted, resumed = resumed_beside("robot-push-simple", "td3", "se", 24, stop_at=10)
        scores = [
            (uninterrupted.train_episode()[0]["score"], resumed.train_episode()[0]["score"])
            for _ in range(5)
        ]
    finally:
        torch.set_flush_denormal(False)
    assert [a for a, _ in scores] == [b for _, b in scores]


def smoke_run(tmp_path, episodes: int, seed: int):
    """A finished TD3fD smoke run of Push-Simple, untracked: its folder."""
    recipe = load_recipe(
        recipe_path("robot-push-simple", "td3"),
        profile="smoke",
        overrides=[f"train.episodes={episodes}", "tracking.rerun_every=0"],
    )
    run_dir = tmp_path / "run"
    train(recipe, get_variant("rlfd"), seed=seed, run_dir=run_dir)
    return run_dir


def killed_run(tmp_path, episodes: int, stop_at: int, seed: int):
    """A TD3fD smoke run of Push-Simple, untracked, checkpointed every episode and killed after
    episode ``stop_at``: a run in progress, with its checkpoint and the previous one."""
    recipe = load_recipe(
        recipe_path("robot-push-simple", "td3"),
        profile="smoke",
        overrides=[
            f"train.episodes={episodes}",
            "tracking.rerun_every=0",
            "tracking.checkpoint_every=1",
        ],
    )

    def stop(episode, metrics):
        if episode == stop_at:
            raise KeyboardInterrupt

    run_dir = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train(recipe, get_variant("rlfd"), seed=seed, run_dir=run_dir, progress=stop)
    return run_dir


def test_a_finished_run_keeps_one_checkpoint_once_it_reads_back(tmp_path):
    run_dir = smoke_run(tmp_path, episodes=2, seed=2)
    assert (run_dir / CHECKPOINT).is_file() and not (run_dir / PREVIOUS_CHECKPOINT).exists()
    assert load_checkpoint(run_dir)[0]["episode"] == 2


def test_corrupt_checkpoint_falls_back_or_refuses(tmp_path, serlfd_command):
    run_dir = killed_run(tmp_path, episodes=5, stop_at=3, seed=2)
    good, _ = load_checkpoint(run_dir)
    assert good["episode"] == 3
    (run_dir / CHECKPOINT).write_bytes(b"\x00garbage")
    with pytest.warns(UserWarning, match="unusable"):
        state, path = load_checkpoint(run_dir)
    assert path.name == PREVIOUS_CHECKPOINT and state["episode"] == 2
    (run_dir / PREVIOUS_CHECKPOINT).unlink()
    with pytest.raises(SerlfdError) as info:
        load_checkpoint(run_dir)
    assert str(run_dir) in info.value.line() and CHECKPOINT in info.value.line()

    result = subprocess.run(
        serlfd_command + ["train", "--resume", str(run_dir), "--no-track"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert (
        result.returncode == 2
        and "no usable checkpoint" in result.stderr
        and "Traceback" not in result.stderr
    )
    assert json.loads((run_dir / "run.json").read_text())["seed"] == 2


def test_a_checkpoint_whose_world_pybullet_cannot_restore_is_one_line(tmp_path, serlfd_command):
    """The checkpoint's pybullet world (a ``saveBullet`` file) damaged in a way its unpickling
    does not see: ``--resume`` stops with the checkpoint's path and what failed, and the files
    stay as they were."""
    import torch

    from serlfd_cli.grid.checkpoints import plain_state

    run_dir = smoke_run(tmp_path, episodes=2, seed=3)
    state, _ = load_checkpoint(run_dir)
    assert state["world"].dtype == torch.uint8 and state["world"].numel() > 1000
    state["world"] = torch.frombuffer(bytearray(b"not a bullet file" * 8), dtype=torch.uint8)
    torch.save(plain_state(state), run_dir / CHECKPOINT)
    before = (run_dir / CHECKPOINT).read_bytes()
    result = subprocess.run(
        serlfd_command + ["train", "--resume", str(run_dir), "--no-track"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    last = result.stderr.strip().splitlines()[-1]
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert str(run_dir / CHECKPOINT) in last and "could not restore the world" in last, last
    assert (run_dir / CHECKPOINT).read_bytes() == before


@pytest.mark.parametrize("how", ["sigint", "interrupt_main", "sigterm"])
def test_an_interrupt_during_a_checkpoint_write_waits_for_the_file(tmp_path, how):
    """Ctrl-C, Ray's cancel (``_thread.interrupt_main``) or a SIGTERM in the middle of a
    checkpoint's write: the new checkpoint is complete and in place, then the interrupt comes."""
    import _thread

    import torch

    from serlfd_cli.grid.checkpoints import save_checkpoint

    class Trainer:
        def state_dict(self):
            if how == "sigint":
                os.kill(os.getpid(), signal.SIGINT)
            elif how == "interrupt_main":
                _thread.interrupt_main()
            else:
                os.kill(os.getpid(), signal.SIGTERM)
            return {"episode": 7, "weights": torch.arange(1000.0)}

    def stop(signum, frame):
        raise KeyboardInterrupt

    # Python's own Ctrl-C handler, even where the suite inherited SIGINT ignored (a background job)
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    previous = signal.signal(signal.SIGTERM, stop)
    try:
        with pytest.raises(KeyboardInterrupt):
            save_checkpoint(Trainer(), tmp_path)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # given back
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)
    state, path = load_checkpoint(tmp_path)
    assert path.name == "checkpoint.pt" and state["episode"] == 7
    assert not (tmp_path / "checkpoint.pt.tmp").exists()
