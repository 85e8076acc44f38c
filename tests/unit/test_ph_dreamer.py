"""PH-Dreamer's hooks on the shared agent: which losses exist in which stage, where gradients go."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from phbench.batch import Batch
from phbench.build import instantiate_agent
from tests.helpers import compose_config

B, T, A, NQ = 2, 10, 6, 9
WALKER = {
    "task": "walker_walk",
    "nq": NQ,
    "act_dim": A,
    "agent_dt": 0.05,
    "joint_kinds": ("slide", "slide") + ("hinge",) * 7,
    "rootx": 1,
}
BUDGET = 2000
STAGE1, STAGE2 = 100, 1700  # env frames: 5% and 85% of the budget


def build(method: str, env_spec: dict | None = None):
    cfg = compose_config(f"method={method}", "model=tiny")
    torch.manual_seed(0)
    return instantiate_agent(cfg, (3, 64, 64), A, dict(env_spec or WALKER), BUDGET)


def fake_batch(agent) -> Batch:
    torch.manual_seed(1)
    is_first = torch.zeros(B, T)
    is_first[0, 5] = 1
    return Batch(
        image=torch.randint(0, 255, (B, T, 3, 64, 64), dtype=torch.uint8),
        action=torch.randn(B, T, A),
        reward=torch.randn(B, T),
        is_first=is_first,
        is_last=torch.zeros(B, T),
        is_terminal=torch.zeros(B, T),
        qpos=0.05 * torch.randn(B, T + 1, NQ).cumsum(1),
        energy=100 * torch.rand(B, T + 1, 2),
        init=agent.dynamics.initial(B, "cpu"),
        env_index=torch.zeros(B, dtype=torch.long),
        start=torch.zeros(B, dtype=torch.long),
    )


def update(agent, frames: int) -> tuple[dict[str, torch.Tensor], set[str]]:
    """The agent's real `training_step`, with the optimiser step replaced by a bare backward."""
    agent.set_env_frames(frames)
    seen: dict[str, torch.Tensor] = {}

    def backward_only(losses: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        seen.update(losses)
        agent.zero_grad(set_to_none=True)
        agent.scaled_total(losses).backward()
        return {}

    agent.optimize = backward_only
    agent.log_metrics = lambda losses, metrics: None
    agent.training_step(fake_batch(agent), 0)
    moved = {
        name.split(".")[0]
        for name, p in agent.named_parameters()
        if p.grad is not None and p.grad.abs().sum() > 0
    }
    return seen, moved


@pytest.mark.filterwarnings("ignore")
def test_stage1_trains_both_branches_and_stage2_only_the_actor_critic() -> None:
    agent = build("ph_dreamer")
    losses, moved = update(agent, STAGE1)
    assert {"barlow", "ph", "energy"} <= set(losses) and "constraints" not in losses
    assert all(torch.isfinite(v) for v in losses.values())
    assert {"encoder", "dynamics", "projector", "shadow", "energy_model"} <= moved
    losses, moved = update(agent, STAGE2)
    assert set(losses) == {"policy", "value", "repval", "constraints"}
    assert moved == {"behavior"}  # frozen world model, PH module and energy model
    assert agent.energy_model.frozen and int(agent.dual.updates) == 1


@pytest.mark.filterwarnings("ignore")
def test_curriculum_weight_is_linear_then_flat() -> None:
    agent = build("ph_dreamer")
    weights = []
    for frames in (0, 100, 200, 400, 1000):
        agent.set_env_frames(frames)
        weights.append(agent.ph_weight())
    assert weights == pytest.approx([0.0, 0.25, 0.5, 1.0, 1.0])


@pytest.mark.filterwarnings("ignore")
@pytest.mark.parametrize(
    ("method", "present", "absent"),
    [
        ("ph_dreamer_wo_implicit", {"energy"}, {"ph"}),
        ("ph_dreamer_wo_explicit", {"ph"}, {"energy"}),
    ],
)
def test_ablations_drop_one_branch(method: str, present: set, absent: set) -> None:
    agent = build(method)
    losses, _ = update(agent, STAGE1)
    assert present <= set(losses) and not absent & set(losses)
    assert (agent.shadow is None) == ("ph" in absent)
    assert (agent.energy_model is None) == ("energy" in absent)
    losses, moved = update(agent, STAGE2)  # both keep the two-stage freeze
    assert moved == {"behavior"}
    assert ("constraints" in losses) == (agent.energy_model is not None)


@pytest.mark.filterwarnings("ignore")
def test_evaluation_probes_shapes_and_invalid_histories() -> None:
    agent = build("ph_dreamer")
    update(agent, STAGE1)  # the normalisers hold real statistics
    steps = 20
    is_first = np.zeros(steps, dtype=bool)
    is_first[0] = True
    trace = {
        "qpos": 0.05 * np.random.default_rng(0).standard_normal((steps, NQ)).cumsum(0),
        "energy": np.random.default_rng(1).random((steps, 2)),
        "action": np.zeros((steps, A), dtype=np.float32),
        "is_first": is_first,
    }
    deter = np.random.default_rng(2).standard_normal((steps, agent.dynamics.deter_dim))
    probes = agent.evaluation_probes(trace, deter.astype(np.float32))
    assert probes["ph_x"].shape == (steps, 32)
    for key in ("energy_true", "energy_pred_current", "energy_pred_next"):
        assert probes[key].shape == (steps,)
    assert np.isnan(probes["energy_pred_current"][:3]).all()  # no full history yet
    assert np.isfinite(probes["energy_pred_current"][3:]).all()
    np.testing.assert_allclose(probes["energy_true"], trace["energy"].sum(-1))


@pytest.mark.filterwarnings("ignore")
def test_joint_spec_from_suite_when_env_spec_lacks_it() -> None:
    spec = {k: v for k, v in WALKER.items() if k not in ("joint_kinds", "rootx")}
    agent = build("ph_dreamer_wo_implicit", spec)
    assert agent.energy_model.joints.rootx == 1 and agent.energy_model.joints.dim == NQ


@pytest.mark.filterwarnings("ignore")
def test_energy_alignment_pairs_each_state_with_the_action_executed_from_it() -> None:
    """`energy_pred_next[t]` is the step from the history ending at `qpos[t]` under
    `action[t]` (chosen after observation t, executed until t + 1); an off-by-one in either
    index gives another, known prediction and fails."""
    agent = build("ph_dreamer")
    update(agent, STAGE1)
    steps, k = 12, agent.energy_model.history
    rng = np.random.default_rng(3)
    is_first = np.zeros(steps, dtype=bool)
    is_first[0] = True
    trace = {
        "qpos": 0.2 * rng.standard_normal((steps, NQ)).cumsum(0),
        "energy": rng.random((steps, 2)),
        "action": np.where(np.arange(steps)[:, None] % 2 == 0, 0.9, -0.9)
        * np.ones((steps, A), dtype=np.float32),  # alternates, so a shifted action differs
        "is_first": is_first,
    }
    deter = np.zeros((steps, agent.dynamics.deter_dim), dtype=np.float32)
    probes = agent.evaluation_probes(trace, deter)
    model = agent.energy_model

    def predicted(t: int, action_index: int, history_end: int) -> tuple[float, float]:
        history = torch.tensor(trace["qpos"][history_end - k + 1 : history_end + 1][None]).float()
        action = torch.tensor(trace["action"][action_index][None])
        with torch.enable_grad():
            energy_t, energy_next, _, _ = model.step(history, action, agent.dt)
        return float(model.denormalise(energy_t)), float(model.denormalise(energy_next))

    for t in range(k - 1, steps):
        current, post_action = predicted(t, t, t)
        assert probes["energy_pred_current"][t] == pytest.approx(current, rel=1e-5)
        assert probes["energy_pred_next"][t] == pytest.approx(post_action, rel=1e-5)
        _, stale_action = predicted(t, t - 1, t)
        tolerance = 1e-5 * abs(post_action)  # that of the equalities above
        assert abs(stale_action - post_action) > 10 * tolerance
        if t + 1 < steps:
            _, shifted_state = predicted(t, t, t + 1)
            assert abs(shifted_state - post_action) > 10 * tolerance
