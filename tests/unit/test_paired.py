"""The paired stage-2 experiment's pieces: the physics-free constraint, a one-constraint dual
ascent, a fork's fresh stage 2, the analysis against hand-computed numbers, and the paired
evaluation's common random numbers."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from phbench.metrics.stats import t_interval
from phbench.ph.constraints import CONSTRAINT_NAMES, DualAscent, action_l2_constraint
from phbench.report import paired
from tests.helpers import make_agent


def test_action_l2_value_and_gradient_by_hand() -> None:
    action = torch.tensor([[0.5, -1.0], [0.0, 0.2]], requires_grad=True)
    value = action_l2_constraint(action)
    # (0.25 + 1.0 + 0.0 + 0.04) / 2 samples
    torch.testing.assert_close(value, torch.tensor(0.645))
    (grad,) = torch.autograd.grad(value, action)
    torch.testing.assert_close(grad, torch.tensor([[0.5, -1.0], [0.0, 0.2]]))  # 2 a / N


def test_one_constraint_runs_the_same_calibration_and_ascent() -> None:
    dual = DualAscent(
        calibration_updates=2, lr=0.1, margin=0.5, names=CONSTRAINT_NAMES["action_l2"]
    )
    for value in (2.0, 4.0):
        penalty, stats = dual.penalty(torch.tensor(value))
        assert penalty.item() == 0.0 and stats["calibrating"] == 1
        dual.step(torch.tensor(value))
    # Cbar = 3, mean |C| = 3: eps = 1 - 0.5; at C = 3 the violation is 1 - 0.5 = 0.5.
    dual.step(torch.tensor(3.0))
    torch.testing.assert_close(dual.lambda_action, torch.tensor(0.05))
    penalty, stats = dual.penalty(torch.tensor(1.5, requires_grad=True))
    torch.testing.assert_close(penalty, torch.tensor(0.05 * (1.5 / 3 - 0.5)))
    assert set(k for k in dual.state_dict() if k.startswith("lambda")) == {"lambda_action"}


@pytest.fixture(scope="module")
def ph_agent(walker_info):
    return make_agent("ph_dreamer", walker_info, "budget.env_frames=20000")


def test_stage2_starts_at_the_first_frame_of_stage_2(ph_agent) -> None:
    (start,) = ph_agent.stage_start_frames()
    assert start == 16_000
    ph_agent.set_env_frames(start - 1)
    assert not ph_agent.in_stage2()
    ph_agent.set_env_frames(start)
    assert ph_agent.in_stage2()
    ph_agent.set_env_frames(0)


def test_a_fork_replaces_the_dual_state_and_refuses_a_begun_one(walker_info, ph_agent) -> None:
    l2 = make_agent(
        "ph_dreamer",
        walker_info,
        "budget.env_frames=20000",
        "method.constraints.kind=action_l2",
        "method.constraints.calibration_updates=7",
    )
    checkpoint = {"state_dict": {k: v.clone() for k, v in ph_agent.state_dict().items()}}
    l2.start_fork(checkpoint)
    l2.load_state_dict(checkpoint["state_dict"])  # strict: the kinds' buffers were swapped
    assert int(l2.dual.calibration_updates) == 7 and l2.dual.NAMES == ("action",)
    begun = {"state_dict": {**checkpoint["state_dict"], "dual.updates": torch.tensor(3)}}
    with pytest.raises(ValueError, match="3 dual steps"):
        l2.start_fork(begun)


def frame(arm: str, fork_seed: int, parent_seed: int, returns, tec) -> pd.DataFrame:
    n = len(returns)
    return pd.DataFrame(
        {
            "parent_seed": parent_seed,
            "arm": arm,
            "fork_seed": fork_seed,
            "episode": range(n),
            "start_state": [f"s{e}" for e in range(n)],
            "pair": f"pair-of-parent-{parent_seed}",
            "return": returns,
            "tec_work": tec,
            "tec_heat": 0.0,
            "msj": 1.0,
            "mean_abs_action": 0.5,
            "upright_fraction": 1.0,
        }
    )


def test_the_analysis_by_hand() -> None:
    rows = []
    # Two parents, two episodes each. frozen seeds (returns 100/110 and 104/114; TEC 10 and 40),
    # strong halves TEC at parent 0 and quarters it at parent 1.
    for p, scale in ((0, 1.0), (1, 2.0)):
        rows += [
            frame("frozen", 0, p, [100 * scale, 110 * scale], [10.0, 10.0]),
            frame("frozen", 1, p, [104 * scale, 114 * scale], [40.0, 40.0]),
            frame("strong", 0, p, [102 * scale, 112 * scale], [10.0 / scale, 10.0 / scale]),
        ]
    episodes = paired.episode_measures(pd.concat(rows, ignore_index=True))
    paired.check_pairing(episodes)
    contrast = paired.Contrast("strong", "frozen", ("tec", "return"), primary=True)
    table = paired.contrast_rows(episodes, [contrast], "frozen").set_index("measure")
    # Reference per episode: mean of the frozen seeds' log TEC = log 20; strong: log 10, log 5.
    tec = table.loc["tec"]
    assert tec["parent0"] == pytest.approx(np.log(10 / 20))
    assert tec["parent1"] == pytest.approx(np.log(5 / 20))
    values = [np.log(0.5), np.log(0.25)]
    assert tec["mean"] == pytest.approx(np.mean(values))
    low, high = t_interval(values)
    assert (tec["low"], tec["high"]) == pytest.approx((low, high))
    assert tec["same_sign"] and not tec["detected"]  # 2 parents: t(1) interval spans 0
    # A/A: seed 1 - seed 0 of log TEC is log 4 at both parents, in return 4 and 8.
    assert tec["aa_mean"] == pytest.approx(np.log(4))
    ret = table.loc["return"]
    assert ret["parent0"] == pytest.approx(0.0) and ret["parent1"] == pytest.approx(0.0)
    assert ret["aa_mean"] == pytest.approx(6.0)
    assert ret["equal_return"]  # [0, 0] lies within +/-10% of the reference's mean return


def test_a_detection_needs_the_interval_and_every_parent() -> None:
    rows = []
    for p, factor in enumerate((0.50, 0.52, 0.48, 0.51)):
        rows += [
            frame("frozen", 0, p, [100, 100], [10.0, 10.0]),
            frame("frozen", 1, p, [100, 100], [10.0, 10.0]),
            frame("strong", 0, p, [100, 100], [10 * factor, 10 * factor]),
        ]
    episodes = paired.episode_measures(pd.concat(rows, ignore_index=True))
    table = paired.contrast_rows(
        episodes, [paired.Contrast("strong", "frozen", ("tec",), True)], "frozen"
    )
    assert bool(table["detected"].iloc[0])
    rows[-1] = frame("strong", 0, 3, [100, 100], [12.0, 12.0])  # one parent the other way
    episodes = paired.episode_measures(pd.concat(rows, ignore_index=True))
    table = paired.contrast_rows(
        episodes, [paired.Contrast("strong", "frozen", ("tec",), True)], "frozen"
    )
    assert not bool(table["detected"].iloc[0]) and not bool(table["same_sign"].iloc[0])


def test_a_primary_contrast_is_pending_until_every_planned_parent_is_in() -> None:
    """Three parents that agree and whose interval excludes 0 are not a detection when the plan
    has four; the fourth makes it one."""
    rows = []
    for p, factor in enumerate((0.50, 0.52, 0.48, 0.51)):
        rows += [
            frame("frozen", 0, p, [100, 100], [10.0, 10.0]),
            frame("frozen", 1, p, [100, 100], [10.0, 10.0]),
            frame("strong", 0, p, [100, 100], [10 * factor, 10 * factor]),
        ]
    contrast = [paired.Contrast("strong", "frozen", ("tec",), True)]
    three = paired.episode_measures(pd.concat(rows[:9], ignore_index=True))
    row = paired.contrast_rows(three, contrast, "frozen", parents_planned=4).iloc[0]
    assert row["parents"] == 3 and row["high"] < 0 and row["same_sign"]
    assert not row["complete"] and not row["detected"]
    four = paired.episode_measures(pd.concat(rows, ignore_index=True))
    row = paired.contrast_rows(four, contrast, "frozen", parents_planned=4).iloc[0]
    assert row["complete"] and row["detected"]


def test_the_plans_contrasts_cover_every_measure_of_each_pair_once() -> None:
    """strong vs frozen is primary on TEC and exploratory on return and MSJ; paper vs
    r2_continue primary on TEC and return, and no other arm pair is primary."""
    plan = {
        "reference": "frozen",
        "arms": {"frozen": {}, "paper": {}, "strong": {}, "action_l2": {}, "r2_continue": {}},
        "primary": [
            {"arm": "strong", "against": "frozen", "measures": ["tec"]},
            {"arm": "paper", "against": "r2_continue", "measures": ["tec", "return"]},
        ],
    }
    found = {
        (c.arm, c.against, m): c.primary for c in paired.contrasts_of(plan) for m in c.measures
    }
    assert len(found) == sum(1 for c in paired.contrasts_of(plan) for _ in c.measures)  # once
    assert {k for k, primary in found.items() if primary} == {
        ("strong", "frozen", "tec"),
        ("paper", "r2_continue", "tec"),
        ("paper", "r2_continue", "return"),
    }
    for arm in ("paper", "strong", "action_l2", "r2_continue"):
        assert all((arm, "frozen", m) in found for m in paired.MEASURES)
    assert all(("action_l2", "strong", m) in found for m in paired.MEASURES)


def test_runs_from_different_start_states_are_refused() -> None:
    a = frame("frozen", 0, 0, [1.0, 2.0], [1.0, 1.0])
    b = frame("strong", 0, 0, [1.0, 2.0], [1.0, 1.0]).assign(start_state=["s0", "other"])
    with pytest.raises(ValueError, match="different start states"):
        paired.check_pairing(paired.episode_measures(pd.concat([a, b])))


def test_runs_descending_from_another_parent_state_are_refused() -> None:
    """A parent trained again (another kept pair) cannot be paired with forks of the first."""
    a = frame("frozen", 0, 0, [1.0, 2.0], [1.0, 1.0])
    b = frame("strong", 0, 0, [1.0, 2.0], [1.0, 1.0]).assign(pair="retrained")
    other_parent = frame("strong", 0, 1, [1.0, 2.0], [1.0, 1.0])
    paired.check_pairing(paired.episode_measures(pd.concat([a, other_parent])))
    with pytest.raises(ValueError, match="different parent states.*retrained"):
        paired.check_pairing(paired.episode_measures(pd.concat([a, b])))


def test_a_forks_own_generators_draw_from_its_stream() -> None:
    """A run from frame 0 seeds its local generators with the frame clock (as the committed runs
    did); two forks of one pair at the same frame draw apart, one fork's rerun draws the same."""
    from types import SimpleNamespace

    from phbench.agent import WorldModelAgent

    def seed(stream, frames):
        return WorldModelAgent.local_generator_seed(
            SimpleNamespace(fork_stream=stream, frames_seen=frames)
        )

    assert seed(None, 16_004) == 16_004
    assert seed(11, 16_004) == seed(11, 16_004)
    assert len({seed(11, 16_004), seed(12, 16_004), seed(11, 16_008)}) == 3
    assert all(0 <= seed(s, 16_004) < 2**63 for s in range(50))


def test_paired_episodes_share_start_states_and_noise(walker_info) -> None:
    """Two different policies: episode e starts from the same physics state and draws the same
    noise in both; the same policy twice gives the same rows."""
    from phbench import paired_eval
    from phbench.probes import LoadedRun
    from tests.helpers import compose_config

    cfg = compose_config(
        "method=r2dreamer", "model=tiny", "env.task=walker_walk", "env.time_limit=20"
    )
    noise: list[list[bytes]] = []

    def loaded(seed: int) -> LoadedRun:
        agent = make_agent("r2dreamer", walker_info, seed=seed).eval()
        act = agent.act

        def spy(obs, state, explore):
            if state is None:  # the episode's first step: what the generator holds now
                noise[-1].append(torch.get_rng_state().numpy().tobytes())
            return act(obs, state, explore)

        agent.act = spy
        return LoadedRun(agent, cfg, None)

    results = []
    for seed in (0, 1, 0):
        noise.append([])
        run = loaded(seed)
        results.append(pd.DataFrame([paired_eval.episode(run, e, "p") for e in range(2)]))
    first, other, again = results
    assert list(first["start_state"]) == list(other["start_state"])
    assert first["start_state"].nunique() == 2  # two episodes, two start states
    assert noise[0] == noise[1] == noise[2]
    assert not first["mean_abs_action"].equals(other["mean_abs_action"])  # other policies
    pd.testing.assert_frame_equal(first, again)
    assert (first["length"] == 10).all() and first["upright_fraction"].between(0, 1).all()


def test_paired_eval_refuses_runs_of_different_tasks(tmp_path) -> None:
    from phbench import paired_eval

    for name, task in (("a", "walker_walk"), ("b", "cheetah_run")):
        (tmp_path / name / ".hydra").mkdir(parents=True)
        (tmp_path / name / ".hydra" / "config.yaml").write_text(
            f"env: {{task: {task}, image_size: 64, action_repeat: 2, time_limit: 1000, "
            "camera: null}\n"
        )
    with pytest.raises(paired_eval.PairedEvalError, match="walker_walk.*cheetah_run"):
        paired_eval.check_same_task([tmp_path / "a", tmp_path / "b"])


def test_the_paired_plan_forks_every_arm_from_each_parent_after_it(tmp_path) -> None:
    """reproduce/paired.py: per parent, the parent, its gradient check and pair evaluation, then
    six forks (frozen twice) each followed by its evaluation; every fork needs its parent and
    carries its arm's overrides; a parent's jobs come before the next parent's."""
    from phbench.report import catalog
    from tests.scripts import load_script

    script = load_script("paired")
    experiment = catalog.experiment("stage2_paired")
    layout = script.Layout(experiment, tmp_path / "runs", tmp_path / "scores")
    queue = script.jobs(layout, [0, 1], episodes=20, threads=1)
    names = [job.name for job in queue]
    assert len(queue) == 2 * (3 + 2 * 6)
    assert names.index("parent 1") > names.index("evaluate 0 r2_continue 0")
    forks = [job for job in queue if job.name.startswith("fork 0 ")]
    assert [j.name for j in forks] == [
        "fork 0 frozen 0",
        "fork 0 frozen 1",
        "fork 0 paper 0",
        "fork 0 strong 0",
        "fork 0 action_l2 0",
        "fork 0 r2_continue 0",
    ]
    assert all(job.needs == ["parent 0"] for job in forks)
    l2 = next(j for j in forks if "action_l2" in j.name).command
    assert "method.constraints.kind=action_l2" in l2 and "fork.frames=16000" in l2
    assert "fork.seed=1" in forks[1].command
    evaluation = next(j for j in queue if j.name == "evaluate 0 strong 0")
    assert evaluation.needs == ["fork 0 strong 0"] and "--episodes" in evaluation.command
    assert not any(job.done() for job in queue)  # nothing on disk yet
