"""Where the SAC discriminator's log q(a|s) of stored actions goes (issue 16), from finished runs.

For each finished SACfD+SE run folder of ``results/runs`` (its last checkpoint), the success and
failure transitions the discriminator trains on (the newest 2,048 of each) are scored under the
final policy, and
log q(a|s) is split into its parts (``serlfd_cli.agents.sac.squashed_gaussian_log_prob``):

- ``gauss`` = -0.5 z^2 summed over the action's components, z = (atanh a - mu) / sigma, the part
  that runs away when the policy narrows around actions that are not the stored ones;
- ``log_sigma`` = -sum log sigma (positive for a narrow policy) and ``jacobian`` = -sum log(1-a^2).

It also gives the share of stored action components at the clip (|a| >= 1 - 2 log_q_epsilon),
the policy's mean sigma, and log q of the policy's own fresh actions for comparison. Nothing is
written to the runs.

    python scripts/sac_logq_anatomy.py            # results/claim3-sac/logq_anatomy.csv
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import torch

from serlfd_cli.algorithm import Trainer
from serlfd_cli.grid.checkpoints import RUN_INFO, load_checkpoint
from serlfd_cli.recipes import Recipe
from serlfd_cli.variants import get_variant

RUNS = Path("results/runs")
OUT = Path("results/claim3-sac/logq_anatomy.csv")
SAMPLE = 2048


def anatomy(trainer: Trainer, buffer) -> dict[str, float]:
    agent = trainer.agent
    sample = buffer.newest(SAMPLE)  # no random draw
    x, p, a = (trainer._tensor(getattr(sample, k)) for k in ("x", "p", "a"))
    with torch.no_grad():
        u = trainer._utilities(x) if trainer.agent_state.needs_u else None
        z_state = trainer.agent_state(p, u)
        mean, log_std = (t.double() for t in agent.actor(x, z_state))
        eps = agent.config.log_q_epsilon
        a_unit = agent.stored_unit_action(a)
        pre = torch.atanh(a_unit)
        z = (pre - mean) / log_std.exp()
        gauss = (-0.5 * z**2 - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_sigma = (-log_std).sum(-1)
        jac = -(torch.log1p(a_unit) + torch.log1p(-a_unit)).sum(-1)
        log_q = agent.log_q(x, z_state, a).double()
        _, fresh = agent._sample(x, z_state)
    at_bound = (a_unit.abs() >= 1 - 2 * eps).double()
    return {
        "n": len(sample.idx),
        "log_q_median": float(log_q.median()),
        "log_q_p05": float(log_q.quantile(0.05)),
        "log_q_min": float(log_q.min()),
        "gauss_median": float(gauss.median()),
        "log_sigma_median": float(log_sigma.median()),
        "jacobian_median": float(jac.median()),
        "sigma_mean": float(log_std.exp().mean()),
        "share_at_bound": float(at_bound.mean()),
        "z_abs_median_at_bound": float(z.abs()[at_bound.bool()].median())
        if at_bound.any()
        else float("nan"),
        "z_abs_median_inside": float(z.abs()[~at_bound.bool()].median())
        if (~at_bound.bool()).any()
        else float("nan"),
        "fresh_log_q_median": float(fresh.double().median()),
    }


def main() -> None:
    rows = []
    for run_dir in sorted(RUNS.glob("*_sac_se*")):
        info = json.loads((run_dir / RUN_INFO).read_text())
        state, _ = load_checkpoint(run_dir)
        recipe = Recipe.model_validate(info["recipe"])
        if state["episode"] < recipe.train.episodes:
            continue  # still training (or stopped): finished runs only
        trainer = Trainer(recipe, get_variant(info["variant"]), info["seed"])
        trainer.load_state_dict(state)
        for name, buffer in (
            ("success", trainer.buffers.success),
            ("failure", trainer.buffers.failure),
        ):
            if buffer is None or len(buffer) == 0:
                continue
            rows.append(
                {
                    "domain": recipe.domain,
                    "label": info.get("label") or info["variant"],
                    "seed": info["seed"],
                    "episode": state["episode"],
                    "log_q_epsilon": trainer.agent.config.log_q_epsilon,
                    "log_q_min_floor": trainer.agent.config.log_q_min,
                    "class": name,
                    **anatomy(trainer, buffer),
                }
            )
        trainer.env.close()
    df = pd.DataFrame(rows)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(OUT, index=False, float_format="%.4g")
    print(df.to_string(index=False, float_format=lambda v: f"{v:.3g}"))


if __name__ == "__main__":
    main()
