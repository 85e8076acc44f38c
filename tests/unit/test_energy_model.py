"""Properties of the explicit energy model (docs/methods/ph_dreamer.md §2-§3)."""

from __future__ import annotations

import pytest
import torch

from phbench.ph.energy_model import EnergyModel, JointSpec

SPEC = JointSpec(("slide", "slide", "hinge", "hinge", "hinge"), rootx=0)  # a tiny planar walker
A = 2


def random_model(seed: int, hidden: int = 32, std: float = 0.3) -> EnergyModel:
    """A float64 model with every parameter random (the backbone init is too close to trivial)."""
    torch.manual_seed(seed)
    model = EnergyModel(SPEC, A, hidden=hidden, tcn_channels=16, action_hidden=8).double()
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.normal_(0.0, std)
    return model


def random_state(n: int = 16) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    q = torch.randn(n, SPEC.dim, dtype=torch.float64)
    p = torch.randn(n, SPEC.dim, dtype=torch.float64)
    return q, p, torch.randn(n, A, dtype=torch.float64)


def random_history(n: int = 16) -> torch.Tensor:
    start = 2 * torch.randn(n, 1, SPEC.dim, dtype=torch.float64)
    return start + 0.1 * torch.randn(n, 4, SPEC.dim, dtype=torch.float64).cumsum(1)


def test_joint_spec_features() -> None:
    assert SPEC.slides == [1] and SPEC.hinges == [2, 3, 4] and SPEC.feature_dim == 7
    q = torch.randn(3, SPEC.dim)
    features = random_model(0).float().features(q)
    torch.testing.assert_close(features[:, 0], q[:, 1])
    torch.testing.assert_close(features[:, 1:4], q[:, 2:].sin())
    torch.testing.assert_close(features[:, 4:], q[:, 2:].cos())
    with pytest.raises(ValueError):
        JointSpec(("hinge", "slide"), rootx=0)


@pytest.mark.parametrize(
    ("domain", "task", "rootx", "feature_dim"),
    [
        ("cheetah", "run", 0, 15),
        ("walker", "walk", 1, 15),
        ("hopper", "hop", 0, 11),
        ("reacher", "easy", None, 4),
    ],
)
def test_joint_spec_from_physics(domain: str, task: str, rootx: int | None, feature_dim: int):
    from dm_control import suite

    physics = suite.load(domain, task).physics
    spec = JointSpec.from_physics(physics)
    assert spec.dim == physics.model.nq == physics.model.nv
    assert spec.rootx == rootx and spec.feature_dim == feature_dim


@pytest.mark.parametrize("seed", range(3))
def test_inverse_mass_positive_definite(seed: int) -> None:
    model = random_model(seed)
    q = 5 * torch.randn(64, SPEC.dim, dtype=torch.float64)
    inverse_mass = model.inverse_mass(q)
    torch.testing.assert_close(inverse_mass, inverse_mass.transpose(-1, -2))
    assert torch.linalg.eigvalsh(inverse_mass).min() > 0
    factor = model.inverse_mass_factor(q)
    assert (factor.triu(1) == 0).all() and (factor.diagonal(dim1=-2, dim2=-1) > 1e-3).all()


@pytest.mark.parametrize("seed", range(3))
def test_velocity_is_grad_p_of_hamiltonian(seed: int) -> None:
    model = random_model(seed)
    q, p, _ = random_state()
    p.requires_grad_(True)
    (grad_p,) = torch.autograd.grad(model.hamiltonian(q, p).sum(), p)
    torch.testing.assert_close(model.velocity(q, p), grad_p)
    inverse_mass = model.inverse_mass(q)
    torch.testing.assert_close(grad_p, (inverse_mass @ p.unsqueeze(-1)).squeeze(-1))


@pytest.mark.parametrize("seed", range(3))
def test_energy_rate_is_work_minus_dissipation(seed: int) -> None:
    model = random_model(seed)
    q, p, atilde = random_state()
    q.requires_grad_(True)
    p.requires_grad_(True)
    grad_q, grad_p = torch.autograd.grad(model.hamiltonian(q, p).sum(), (q, p))
    qdot, pdot = model.field(q, p, atilde)
    rate = (grad_q * qdot).sum(-1) + (grad_p * pdot).sum(-1)  # dH/dt along the induced flow
    work, dissipation = model.powers(q, p, atilde)
    torch.testing.assert_close(rate, work - dissipation)
    assert (dissipation > 0).all() and work.abs().max() > 1e-3


def test_rootx_never_moves_the_energy() -> None:
    model = random_model(0)
    q, p, _ = random_state()
    shifted = q.clone()
    shifted[:, SPEC.rootx] += 10.0
    torch.testing.assert_close(model.hamiltonian(shifted, p), model.hamiltonian(q, p))
    assert model.grad_q_hamiltonian(q, p)[:, SPEC.rootx].abs().max() == 0


def test_step_is_translation_invariant_in_rootx() -> None:
    model = random_model(1)
    history, action = random_history(), torch.randn(16, A, dtype=torch.float64)
    shifted = history.clone()
    shifted[..., SPEC.rootx] += 7.5
    base, moved = model.step(history, action, 0.05), model.step(shifted, action, 0.05)
    torch.testing.assert_close(moved[0], base[0])
    torch.testing.assert_close(moved[1], base[1])
    torch.testing.assert_close(moved[3], base[3])
    offset = torch.zeros(SPEC.dim, dtype=torch.float64)
    offset[SPEC.rootx] = 7.5
    torch.testing.assert_close(moved[2], base[2] + offset)


def test_step_samples_are_independent() -> None:
    model = random_model(2)
    history, action = random_history(6), torch.randn(6, A, dtype=torch.float64)
    batched = model.step(history, action, 0.05)
    for i in range(6):
        single = model.step(history[i : i + 1], action[i : i + 1], 0.05)
        for whole, one in zip(batched, single, strict=True):
            torch.testing.assert_close(whole[i : i + 1], one)


def test_step_gradcheck_in_action() -> None:
    model = random_model(3, hidden=8)
    history = random_history(3)
    action = torch.randn(3, A, dtype=torch.float64, requires_grad=True)

    def outputs(action: torch.Tensor) -> tuple[torch.Tensor, ...]:
        _, energy_next, q_next, p_next = model.step(history, action, 0.05)
        return energy_next, q_next, p_next

    assert torch.autograd.gradcheck(outputs, (action,))
    assert torch.autograd.gradgradcheck(lambda a: outputs(a)[0], (action,))


def test_rk4_step_is_close_to_fine_integration() -> None:
    """One RK4 step agrees with many small steps of the same field (the step integrates it)."""
    model = random_model(4)
    history, action = random_history(4), torch.randn(4, A, dtype=torch.float64)
    _, _, q_next, p_next = model.step(history, action, 0.02)
    q = history[:, -1].clone()
    q[:, SPEC.rootx] = 0.0
    p, atilde = model.momentum(history), model.transform_action(action)
    for _ in range(200):  # explicit Euler with dt / 200
        qdot, pdot = model.field(q, p, atilde)
        q, p = q + 1e-4 * qdot, p + 1e-4 * pdot
    q[:, SPEC.rootx] += history[:, -1, SPEC.rootx]
    torch.testing.assert_close(q_next, q.detach(), atol=1e-4, rtol=1e-3)
    torch.testing.assert_close(p_next, p.detach(), atol=1e-4, rtol=1e-3)


def labelled_batch(B: int = 2, T: int = 12) -> tuple[torch.Tensor, ...]:
    """Arrays whose values are their window step: qpos/energy at w equal w, action[t] equals t."""
    steps = torch.arange(T + 1, dtype=torch.float64)
    qpos = steps.view(1, -1, 1).expand(B, T + 1, SPEC.dim).clone()
    energy = steps.expand(B, T + 1).clone()
    action = torch.arange(T, dtype=torch.float64).view(1, -1, 1).expand(B, T, A).clone()
    return qpos, energy, action


def test_samples_alignment_and_episode_mask() -> None:
    model = random_model(0)
    T = 12
    qpos, energy, action = labelled_batch(T=T)
    is_first = torch.zeros(2, T)
    is_first[1, 6] = 1  # window step 7 starts an episode in sequence 1
    batch = model.samples(qpos, energy, action, is_first)
    current = batch["history"][:, -1, 0]  # window step w of each sample
    # history w-3..w, action chosen at w (batch index w), successor w+1
    torch.testing.assert_close(batch["history"][..., 0], current[:, None] + torch.arange(-3, 1.0))
    torch.testing.assert_close(batch["history_next"][..., 0], batch["history"][..., 0] + 1)
    torch.testing.assert_close(batch["action"][:, 0], current)
    torch.testing.assert_close(batch["q_next"][:, 0], current + 1)
    torch.testing.assert_close(batch["energy"], current)
    torch.testing.assert_close(batch["energy_next"], current + 1)
    per_sequence = T - 4 + 1  # w = 3 .. T-1
    assert len(current) == 2 * per_sequence - 4  # the 4 samples whose frames 1..k touch w = 7
    # w = 6: successor 7 crosses; w = 7..9: frames w-2..w include 7; w = 10: history 7..10
    # begins at the episode start, which is allowed
    assert current[per_sequence:].tolist() == [3, 4, 5, 10, 11]


def test_histories_end_at_batch_steps_and_mask_episode_starts() -> None:
    model = random_model(0)
    T = 10
    qpos, _, _ = labelled_batch(T=T)
    is_first = torch.zeros(2, T)
    is_first[0, 5] = 1  # window step 6
    history, valid = model.histories(qpos, is_first)
    assert history.shape == (2, T, 4, SPEC.dim)
    t = torch.arange(T, dtype=torch.float64)
    ends = history[..., -1, 0]  # batch step t ends its history at window step t + 1
    torch.testing.assert_close(ends[:, 2:], (t[2:] + 1).expand(2, -1))
    torch.testing.assert_close(history[:, 2:, :, 0], ends[:, 2:, None] + torch.arange(-3, 1.0))
    assert not valid[:, :2].any()  # would need frames before the context step
    assert valid[1, 2:].all()
    # histories w-3..w cross window step 6 when it lies in w-2..w: w = 6, 7, 8 (t = 5, 6, 7)
    assert valid[0].tolist() == [False, False, True, True, True, False, False, False, True, True]


def test_loss_terms_and_gradient_only_into_energy_model() -> None:
    model = random_model(1)
    T = 16
    qpos = (0.1 * torch.randn(3, T + 1, SPEC.dim, dtype=torch.float64)).cumsum(1)
    energy = 50 + 10 * torch.randn(3, T + 1, dtype=torch.float64)
    action = torch.randn(3, T, A, dtype=torch.float64, requires_grad=True)
    qpos.requires_grad_(True)
    loss, stats = model.loss(qpos, energy, action, torch.zeros(3, T), 0.05)
    torch.testing.assert_close(
        loss.detach(), stats["energy_h"] + stats["energy_q"] + stats["energy_p"]
    )
    loss.backward()
    assert qpos.grad is None and action.grad is None
    without = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.any()]
    assert without == [], f"no gradient from L_energy into {without}"
    assert stats["samples"] == 3 * (T - 3)


def test_normalisers_initialise_track_and_freeze() -> None:
    model = random_model(2)
    T = 10
    qpos = (0.1 * torch.randn(2, T + 1, SPEC.dim, dtype=torch.float64)).cumsum(1)
    energy = 100 + 5 * torch.randn(2, T + 1, dtype=torch.float64)
    action, is_first = torch.zeros(2, T, A, dtype=torch.float64), torch.zeros(2, T)
    model.loss(qpos, energy, action, is_first, 0.05)
    assert 90 < model.energy_mean < 110 and 1 < model.energy_std() < 10
    before = {k: v.clone() for k, v in model.state_dict().items() if not k.endswith("weight")}
    model.loss(qpos, energy + 1000, action, is_first, 0.05)  # the EMA moves 1% of the way
    assert model.energy_mean > before["energy_mean"] + 5
    model.freeze()
    frozen = {k: v.clone() for k, v in model.state_dict().items()}
    model.loss(qpos * 3, energy - 1000, action, is_first, 0.05)
    for key in ("energy_mean", "energy_var", "dq_var"):
        torch.testing.assert_close(model.state_dict()[key], frozen[key])
    joules = torch.tensor([1.0, 50.0, 120.0], dtype=torch.float64)
    torch.testing.assert_close(model.denormalise(model.normalise(joules)), joules)


def test_loss_is_fp32_under_autocast() -> None:
    model = EnergyModel(SPEC, A)
    qpos = torch.randn(2, 9, SPEC.dim).cumsum(1).bfloat16()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss, _ = model.loss(qpos, torch.randn(2, 9), torch.randn(2, 8, A), torch.zeros(2, 8), 0.05)
    assert loss.dtype == torch.float32 and torch.isfinite(loss)
