"""The grid estimate: measured per panel, with and without an SE-Net, at a grown replay."""

from __future__ import annotations

import numpy as np

from serlfd_cli.algorithm.replay import PrioritizedReplay, ReplayConfig
from serlfd_cli.grid.estimate import estimate_grid, grow_replay


def test_grow_replay_copies_agent_rows_up_to_the_asked_size_and_no_further():
    replay = PrioritizedReplay(
        ReplayConfig(capacity=500),
        (3,),
        np.float32,
        2,
        (2,),
        np.float32,
        rng=np.random.default_rng(0),
    )
    rng = np.random.default_rng(0)

    def episode(n):
        return dict(
            x=rng.normal(size=(n, 3)),
            p=np.ones((n, 2)),
            a=rng.uniform(-1, 1, (n, 2)),
            r=np.zeros(n),
            x2=rng.normal(size=(n, 3)),
            p2=np.ones((n, 2)),
            terminated=np.zeros(n, dtype=bool),
        )

    replay.add_demos(**episode(10))
    replay.add_episode(**episode(30))
    grow_replay(replay, 200)
    assert len(replay) == 200
    # the copies are agent rows, never demonstrations
    assert int(replay._arrays["is_demo"][:200].sum()) == 10
    np.testing.assert_array_equal(replay._arrays["x"][40:70], replay._arrays["x"][10:40])
    grow_replay(replay, 10_000)
    assert len(replay) == 500


def test_estimate_times_the_variants_with_and_without_an_se_net():
    est = estimate_grid([("robot-push-simple", "td3")], "smoke", ["rlfd", "se", "se-nu"], 2, 2)
    (panel,) = est.panels
    assert panel.runs == 6
    assert "without SE" in panel.detail and "with SE" in panel.detail
    assert panel.seconds_per_step > 0 and est.seconds > 0
    assert "CPU-hours" in est.describe()
