"""The collapsed-posterior guard: the raw KL is logged beside the clipped loss, and a run whose
raw KL sits below the free bits for most updates is named by phbench-status."""

from __future__ import annotations

import pandas as pd
import torch

from phbench import cli
from phbench.metrics import collapse
from tests.helpers import make_agent, random_batch


def test_the_raw_kl_is_logged_and_is_the_unclipped_mean(walker_info) -> None:
    agent = make_agent("r2dreamer", walker_info)
    batch = random_batch(agent, walker_info, B=2, T=8)
    wm = agent.world_model_pass(batch)
    losses = agent.world_model_losses(batch, wm)
    raw = agent._update_logs["train/wm/kl_raw"]
    from phbench.nets.rssm import categorical_kl

    expected = categorical_kl(wm.post_logits, wm.prior_logits).mean()
    torch.testing.assert_close(raw, expected.detach())
    assert losses["dyn"] >= agent.kl_free  # the loss is clipped, the logged value is not


def test_collapse_needs_most_updates_below_the_free_bits() -> None:
    train = pd.DataFrame({collapse.RAW_KL: [0.2, 0.4, 0.9, 1.5]})
    assert collapse.below_free_bits(train, 1.0) == 0.75
    assert "75%" in collapse.collapse_line(train, 1.0)
    assert collapse.collapse_line(pd.DataFrame({collapse.RAW_KL: [0.2, 3.0]}), 1.0) is None
    assert collapse.below_free_bits(pd.DataFrame({"train/loss/dyn": [1.0]}), 1.0) is None


def test_phbench_report_names_a_collapsed_run(tmp_path, capsys) -> None:
    run = tmp_path / "hrssm" / "walker_stand" / "seed0"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text(
        "kl_free: 1.0\nseed: 0\nmethod: {name: hrssm}\nenv: {task: walker_stand}\n"
        "budget: {name: cpu, env_frames: 20000}\nexperiment_name: x\n"
    )
    (run / "eval.csv").write_text(
        "method,task,seed,env_frames,episode,return,length,tec_work,tec_heat,msj,wall_s\n"
    )
    pd.DataFrame(
        {"step": range(4), "env_frames": [4, 8, 12, 16], collapse.RAW_KL: [0.1, 0.2, 0.3, 2.0]}
    ).to_csv(run / "train.csv", index=False)
    cli.status([str(run)])
    out = capsys.readouterr().out
    assert "warning" in out and "posterior collapsed" in out
