"""PH-Dreamer through the real update: stage 1 is R2-Dreamer for every shared parameter, stage 2's
constraints reach the actor only, act on the policy mean and keep a finite normalisation."""

from __future__ import annotations

import pytest
import torch

from phbench.ph.constraints import DualAscent
from tests.helpers import fit_on_batch
from tests.unit.test_ph_dreamer import BUDGET, STAGE1, STAGE2, build, fake_batch

pytestmark = pytest.mark.filterwarnings("ignore")
UPDATES = 3


def shared_with_r2dreamer(agent, r2) -> dict[str, torch.Tensor]:
    """`agent`'s tensors that R2-Dreamer also has, after copying R2-Dreamer's values in."""
    reference = r2.state_dict()
    own = agent.state_dict()
    shared = {k: v for k, v in reference.items() if k in own}
    assert len(shared) > 80 and all(own[k].shape == v.shape for k, v in shared.items())
    agent.load_state_dict(shared, strict=False)
    return shared


def train_pair(method: str, frames: int, prepare=lambda agent: None):
    """R2-Dreamer and `method` from the same shared weights, UPDATES real updates each on the
    same batch from the same seed; returns both agents and the names of the shared tensors."""
    r2, agent = build("r2dreamer"), build(method)
    names = set(shared_with_r2dreamer(agent, r2))
    prepare(agent)
    batch = fake_batch(r2)
    for model in (r2, agent):
        model.set_env_frames(frames)
        torch.manual_seed(7)
        fit_on_batch(model, batch, UPDATES)
    return r2, agent, names


def assert_bit_identical(r2, agent, names) -> None:
    reference, own = r2.state_dict(), agent.state_dict()
    different = [k for k in sorted(names) if not torch.equal(reference[k], own[k])]
    assert not different, f"{len(different)} shared tensors differ from R2-Dreamer: {different[:5]}"


@pytest.mark.parametrize("method", ["ph_dreamer", "ph_dreamer_wo_implicit", "ph_dreamer_no_freeze"])
def test_stage1_leaves_every_shared_parameter_as_r2dreamer(method: str) -> None:
    r2, agent, names = train_pair(method, STAGE1)
    moved = [k for k in names if k.startswith("behavior.actor")]
    assert moved  # the updates did train: compare against the untrained copy
    assert not torch.equal(build("r2dreamer").state_dict()[moved[0]], r2.state_dict()[moved[0]])
    assert_bit_identical(r2, agent, names)


def test_no_freeze_stage2_with_zero_multipliers_is_r2dreamer() -> None:
    """Calibration (lambda = 0): the constraints' exact-zero term changes nothing shared, and
    the world model keeps training as R2-Dreamer's does."""
    calibration_frames = int(0.81 * BUDGET)  # calibration: the first 10 % of stage 2's frames
    r2, agent, names = train_pair("ph_dreamer_no_freeze", calibration_frames)
    assert int(agent.dual.updates) == UPDATES and agent.dual.calibrating
    assert_bit_identical(r2, agent, names)
    assert not agent.energy_model.frozen  # the energy model keeps its normalisers updating


def after_calibration(agent, lam: float = 0.5) -> None:
    """Stage 2 past calibration with both multipliers above zero."""
    dual: DualAscent = agent.dual
    dual.set_mirrored("updates", dual.host("calibration_updates"))
    for name, (mean, scale) in {"energy": (0.3, 0.3), "smooth": (0.01, 0.2)}.items():
        getattr(dual, f"mean_{name}").fill_(mean)
        getattr(dual, f"mean_abs_{name}").fill_(scale)
        getattr(dual, f"lambda_{name}").fill_(lam)


def constraint_term(agent):
    """The constraint loss of `actor_losses` at stage 2 on the test batch, and the batch."""
    batch = fake_batch(agent)
    agent.set_env_frames(STAGE2)
    with torch.no_grad():
        wm = agent.world_model_pass(batch)
    return agent.actor_losses(batch, wm, None)["constraints"]


@pytest.mark.parametrize("method", ["ph_dreamer", "ph_dreamer_no_freeze"])
def test_constraint_gradient_reaches_the_actor_only(method: str) -> None:
    agent = build(method)
    fit_on_batch(agent, fake_batch(agent), 1)  # stage-1 statistics in the energy normalisers
    after_calibration(agent)
    penalty = constraint_term(agent)
    named = [(n, p) for n, p in agent.named_parameters() if p.requires_grad]
    names, params = [n for n, _ in named], [p for _, p in named]
    grads = torch.autograd.grad(penalty, params, allow_unused=True)
    for name, grad in zip(names, grads, strict=True):
        if name.startswith("behavior.actor."):
            assert grad is not None and grad.abs().sum() > 0, name
        else:
            assert grad is None or not grad.any(), name
    assert all(p.requires_grad for p in agent.energy_model.parameters()) == (
        method == "ph_dreamer_no_freeze"
    )


def test_one_stage2_update_moves_the_actor_and_nothing_of_the_models() -> None:
    agent = build("ph_dreamer")
    fit_on_batch(agent, fake_batch(agent), 1)
    after_calibration(agent)
    before = {k: v.clone() for k, v in agent.state_dict().items()}
    agent.set_env_frames(STAGE2)
    fit_on_batch(agent, fake_batch(agent), 1)  # LaProp + AGC through the Trainer
    after = agent.state_dict()
    logged = {
        k.removeprefix("train/constraints/"): v for k, v in agent.train_metrics.flush().items()
    }
    assert logged["grad_norm_constraint"] > 0 and logged["grad_norm_policy"] > 0
    assert -1.0 <= logged["grad_cosine"] <= 1.0
    assert {"c_energy_sample", "c_smooth_sample", "cbar_smooth", "std_smooth"} <= set(logged)
    frozen = [
        k
        for k in before
        if k.split(".")[0]
        in {
            "encoder",
            "dynamics",
            "reward_head",
            "continue_head",
            "projector",
            "shadow",
            "energy_model",
        }
    ]
    assert len(frozen) > 50
    changed = [k for k in frozen if not torch.equal(before[k], after[k])]
    assert changed == ["energy_model.frozen"] and bool(agent.energy_model.frozen)  # the flag only
    actor = [k for k in before if k.startswith("behavior.actor.")]
    assert all(not torch.equal(before[k], after[k]) for k in actor if k.endswith("weight"))
    assert float(agent.dual.lambda_energy) != 0.5  # one dual step after the primal one


def test_constraints_cannot_be_met_by_the_policy_std() -> None:
    """The constrained quantity is a function of the policy mean: with mu fixed, changing the
    actor's std outputs changes neither C nor any gradient through the std outputs."""
    agent = build("ph_dreamer")
    fit_on_batch(agent, fake_batch(agent), 1)
    after_calibration(agent)
    head, A = agent.behavior.actor.out, agent.act_dim  # outputs: A raw means, then A raw stds
    values = []
    for shift in (0.0, 3.0):
        with torch.no_grad():
            head.bias[A:] += shift  # raw std outputs only
        agent.zero_grad(set_to_none=True)
        penalty = constraint_term(agent)
        penalty.backward()
        values.append(penalty.detach())
        assert not head.weight.grad[A:].any() and not head.bias.grad[A:].any()
        assert head.weight.grad[:A].abs().sum() > 0
    assert torch.equal(values[0], values[1])


def test_smooth_normaliser_stays_finite_when_its_calibration_mean_is_zero() -> None:
    dual = DualAscent(calibration_updates=4, lr=0.5, lambda_cap=10.0)
    for c_smooth in (1.0, -1.0, 3.0, -3.0):  # Cbar_s = 0, mean |C_s| = 2
        dual.step(torch.tensor(1.0), torch.tensor(c_smooth))
    assert float(dual.mean_smooth) == 0.0 and float(dual.mean_abs_smooth) == 2.0
    torch.testing.assert_close(dual.calibration_std("smooth"), torch.tensor(20 / 3).sqrt())
    _, violation = dual.normalised(torch.tensor(1.0), torch.tensor(0.5))
    torch.testing.assert_close(violation, torch.tensor(0.5 / 2.0 + 0.1))  # (C - Cbar)/s + margin
    for _ in range(1000):  # a persistent violation: the multiplier rises to the cap, not beyond
        dual.step(torch.tensor(1.0), torch.tensor(4.0))
        assert 0.0 <= float(dual.lambda_smooth) <= 10.0
    assert float(dual.lambda_smooth) == 10.0


def test_stage_and_calibration_columns() -> None:
    agent = build("ph_dreamer")
    batch = fake_batch(agent)
    for frames, stage, calibrating in ((STAGE1, 1.0, 0.0), (STAGE2, 2.0, 1.0)):
        agent.set_env_frames(frames)
        with torch.no_grad():
            wm = agent.world_model_pass(batch)
        agent.actor_losses(batch, wm, None)
        logged = agent._update_logs  # what the hook logged for the update in progress
        assert logged["train/ph/stage"] == stage
        assert logged["train/constraints/calibrating"] == calibrating
    assert BUDGET * agent.stage2_fraction <= STAGE2
