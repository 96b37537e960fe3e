"""``serlfd eval RUN``: a trained agent's deterministic policy, scored on fresh seeds.

As the field's tools do (the RL zoo's ``enjoy``, Stable-Baselines3's ``evaluate_policy``), the
run's saved weights (``weights.pt``, written when it finished) are loaded into its agent and, for
+SE, its SE-Net, whose utilities u stay in the state as in training; the greedy policy then runs
N episodes whose starts come from a seed the run never trained on (its own seed + 100,000 unless
given). Nothing learns. The mean and std of the scores and the success rate are printed, logged
to the run in MLflow as ``eval_*`` metrics at the run's last episode, and, with ``record``, every
step goes to a Rerun recording with the p and u overlays (``serlfd view FILE`` opens it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from serlfd_cli.errors import SerlfdError
from serlfd_cli.system.files import refuse_link

EVAL_SEED_OFFSET = 100_000


@dataclass
class Evaluation:
    run_dir: Path
    panel: str  # domain/agent
    label: str
    run_seed: int
    seed: int
    episodes: int
    scores: list[float]
    successes: list[bool]
    recording: Path | None = None
    logged_to: str | None = None

    @property
    def mean(self) -> float:
        return float(np.mean(self.scores))

    @property
    def std(self) -> float:
        return float(np.std(self.scores))

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.successes))

    def metrics(self) -> dict[str, float]:
        return {
            "eval_score_mean": self.mean,
            "eval_score_std": self.std,
            "eval_success_rate": self.success_rate,
            "eval_episodes": float(self.episodes),
        }


def load_trained(run_dir: Path, seed: int):
    """The run's trainer (its recipe, variant and demonstrations) with its final weights, its
    env seeded from ``seed``."""
    import torch

    from serlfd_cli.algorithm import Trainer
    from serlfd_cli.grid.runner import read_run_info
    from serlfd_cli.variants import get_variant

    recipe, info = read_run_info(run_dir)
    weights = refuse_link(run_dir / "weights.pt")
    if not weights.is_file():
        raise SerlfdError(
            "no weights.pt: the run has not finished (or was not tracked); resume it first",
            path=run_dir,
        )
    try:
        state = torch.load(weights, map_location="cpu", weights_only=True)
        trainer = Trainer(recipe, get_variant(info["variant"]), seed, demos=info.get("demos"))
        trainer.agent.load_state_dict(state["agent"])
        if trainer.explainer is not None:
            trainer.explainer.load_state_dict(state["explainer"])
    except (OSError, RuntimeError, KeyError, TypeError, ValueError) as exc:
        raise SerlfdError(
            f"not the weights of this run ({type(exc).__name__})", path=weights
        ) from None
    return trainer, info


def evaluate(
    run_dir: Path,
    episodes: int,
    seed: int | None = None,
    record: bool = False,
    progress=None,
) -> Evaluation:
    """Run the greedy policy for ``episodes`` episodes; ``progress(i, score)`` after each."""
    import torch

    from serlfd_cli.grid.runner import read_run_info

    run_dir = Path(run_dir)
    if episodes < 1:
        raise SerlfdError(f"must be at least 1, got {episodes}", field="--episodes")
    torch.set_flush_denormal(True)

    _, info = read_run_info(run_dir)
    seed = int(info["seed"]) + EVAL_SEED_OFFSET if seed is None else seed
    trainer, info = load_trained(run_dir, seed)
    from serlfd_cli.tracking.observers import log_steps

    recorder, path = None, None
    if record:
        from serlfd_cli.tracking.rerun import RerunRecorder

        path = run_dir / f"eval.seed{seed}.{time.strftime('%Y%m%d-%H%M%S')}.rrd"
        refuse_link(path)
        recorder = RerunRecorder(path, f"serlfd-{trainer.recipe.domain}", trainer.predicate_names)
    scores, successes = [], []
    try:
        for i in range(1, episodes + 1):
            ep, _ = trainer.rollout("greedy", record=record, update=False)
            scores.append(float(ep.score))
            successes.append(bool(ep.success))
            if recorder is not None:
                log_steps(recorder, trainer, ep, i)
            if progress is not None:
                progress(i, ep.score)
    finally:
        if recorder is not None:
            recorder.close()
        trainer.env.close()
    panel = f"{trainer.recipe.domain}/{trainer.recipe.agent}"
    return Evaluation(
        run_dir, panel, info["label"], int(info["seed"]), seed, episodes, scores, successes, path
    )


def log_evaluation(result: Evaluation, results: Path, tracking_uri: str | None) -> str | None:
    """The ``eval_*`` metrics on the run's MLflow run, at its last episode; the store's URI
    (masked), or None for a run that was not tracked."""
    from mlflow.entities import Metric

    from serlfd_cli.grid.runner import read_run_info
    from serlfd_cli.tracking import masked_uri
    from serlfd_cli.tracking.mlflow import open_client, resolve_tracking_uri, with_retry

    recipe, info = read_run_info(result.run_dir)
    if not info.get("run_id"):
        return None
    uri = resolve_tracking_uri(results, tracking_uri)
    client = open_client(uri)
    now = int(time.time() * 1000)
    step = recipe.train.episodes
    metrics = [Metric(k, v, now, step) for k, v in result.metrics().items()]
    with_retry(client.log_batch, info["run_id"], metrics=metrics, synchronous=True)
    return masked_uri(uri)
