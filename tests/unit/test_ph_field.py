"""Properties of the implicit PH branch (docs/methods/ph_dreamer.md §1) and the shared RK4 step."""

from __future__ import annotations

import pytest
import torch

from phbench.ph.integrators import rk4_step
from phbench.ph.ph_rssm import PHField, ShadowTransition, scale_action

N, A = 32, 3


def random_field(seed: int, std: float = 0.2) -> PHField:
    """A float64 field whose parameters are all random (zero/identity init would be trivial)."""
    torch.manual_seed(seed)
    field = PHField(N, A).double()
    with torch.no_grad():
        for parameter in field.parameters():
            parameter.normal_(0.0, std)
        field.J_raw.normal_(0.0, 0.5)
        field.R_raw.normal_(0.0, 0.5)
        field.G.normal_(0.0, 0.5)
    return field


@pytest.mark.parametrize("seed", range(5))
def test_structure_skew_and_psd(seed: int) -> None:
    J, R = random_field(seed).structure()
    torch.testing.assert_close(J, -J.T)
    torch.testing.assert_close(R, R.T)
    assert torch.linalg.eigvalsh(R).min() >= -1e-10
    assert J.abs().max() > 0.1 and R.abs().max() > 0.1  # not trivially zero


def test_structure_initialisation_is_canonical() -> None:
    field = PHField(N, A)
    J, R = field.structure()
    half = N // 2
    torch.testing.assert_close(J[:half, half:], torch.eye(half))
    torch.testing.assert_close(J[half:, :half], -torch.eye(half))
    assert J[:half, :half].abs().max() == 0 and J[half:, half:].abs().max() == 0
    torch.testing.assert_close(R, 0.01 * torch.eye(N))


@pytest.mark.parametrize("seed", range(5))
def test_power_balance_and_passivity(seed: int) -> None:
    field = random_field(seed)
    x = torch.randn(16, N, dtype=torch.float64)
    u = torch.randn(16, A, dtype=torch.float64)
    _, R = field.structure()
    grad = field.grad_energy(x)  # (B, N)
    power = (grad * field(x, u)).sum(-1)  # dH/dt along the flow
    dissipated = ((grad @ R) * grad).sum(-1)
    supplied = (field.output(x) * u).sum(-1)  # y^T u with y = G^T grad H
    torch.testing.assert_close(power, supplied - dissipated)
    assert (dissipated > 0).all()
    assert ((grad * field(x, torch.zeros_like(u))).sum(-1) <= 1e-10).all()


def test_grad_energy_matches_finite_differences() -> None:
    field = random_field(0)
    x = torch.randn(4, N, dtype=torch.float64)
    grad = field.grad_energy(x)
    step = 1e-6
    for i in (0, 7, 31):
        shift = torch.zeros_like(x)
        shift[:, i] = step
        numeric = (field.energy(x + shift) - field.energy(x - shift)) / (2 * step)
        torch.testing.assert_close(grad[:, i], numeric, atol=1e-7, rtol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_rk4_energy_drift_shrinks_like_dt4(seed: int) -> None:
    """With R = 0 and G = 0 the flow conserves H; RK4's drift over a fixed horizon is O(dt^4)."""
    field = random_field(seed)
    with torch.no_grad():
        field.R_raw.zero_()
        field.G.zero_()
    x0 = torch.randn(8, N, dtype=torch.float64)
    u = torch.zeros(8, A, dtype=torch.float64)

    def drift(dt: float, horizon: float = 1.0) -> float:
        x = x0
        for _ in range(round(horizon / dt)):
            x = rk4_step(lambda state: field(state, u), x, dt).detach()
        assert (x - x0).norm(dim=-1).mean() > 1.0  # the trajectory actually moves
        return (field.energy(x) - field.energy(x0)).abs().mean().item()

    coarse, fine = drift(0.1), drift(0.05)
    assert fine > 0  # above round-off, so the ratio measures the method's order
    assert coarse / fine > 10, (coarse, fine)


def test_rk4_tuple_state_equals_tensor_state() -> None:
    field = random_field(1)
    x = torch.randn(5, N, dtype=torch.float64)
    u = torch.randn(5, A, dtype=torch.float64)
    half = N // 2
    whole = rk4_step(lambda s: field(s, u), x, 0.1)

    def split_field(state: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        rate = field(torch.cat(state, -1), u)
        return rate[:, :half], rate[:, half:]

    q, p = rk4_step(split_field, (x[:, :half], x[:, half:]), 0.1)
    torch.testing.assert_close(torch.cat([q, p], -1), whole)


def test_rk4_on_linear_field_is_fourth_order_taylor() -> None:
    torch.manual_seed(0)
    matrix = torch.randn(6, 6, dtype=torch.float64)
    x = torch.randn(3, 6, dtype=torch.float64)
    dt = 0.3
    step = dt * matrix.T
    taylor = torch.eye(6, dtype=torch.float64)
    term = torch.eye(6, dtype=torch.float64)
    for order in range(1, 5):
        term = term @ step / order
        taylor = taylor + term
    torch.testing.assert_close(rk4_step(lambda s: s @ matrix.T, x, dt), x @ taylor)


def exact_module(
    seed: int, T: int = 12, restart: int | None = None
) -> tuple[ShadowTransition, torch.Tensor, torch.Tensor]:
    """A shadow transition with identity projection and a deter sequence it predicts exactly,
    except at `restart`, where the sequence jumps to a fresh random state (an episode start)."""
    torch.manual_seed(seed)
    module = ShadowTransition(phys_dim=N, act_dim=A).double()
    module.field.load_state_dict(random_field(seed).state_dict())
    with torch.no_grad():
        module.proj.weight.copy_(torch.eye(N))
        module.proj.bias.zero_()
    action = 2 * torch.randn(2, T, A, dtype=torch.float64)
    x = [torch.randn(2, N, dtype=torch.float64)]
    for t in range(T - 1):  # action[t + 1] drives step t -> t + 1 (docs/backbone.md §2)
        x.append(module.predict(x[-1], scale_action(action[:, t + 1]), 0.05).detach())
        if t + 1 == restart:
            x[-1] = x[-1] + 3.0 * torch.randn_like(x[-1])
    deter = torch.cat([torch.stack(x, 1), torch.randn(2, T, 8, dtype=torch.float64)], -1)
    return module, deter, action


def test_shadow_loss_vanishes_on_its_own_dynamics_with_action_t_plus_1() -> None:
    module, deter, action = exact_module(0)
    is_first = torch.zeros(2, deter.shape[1])
    loss, _ = module.loss(deter, action, is_first, 0.05)
    assert loss.item() < 1e-20
    shifted = torch.roll(action, 1, dims=1)  # the off-by-one alignment must not fit
    assert module.loss(deter, shifted, is_first, 0.05)[0].item() > 1e-6


def test_shadow_loss_masks_pairs_across_episode_start() -> None:
    T, s = 12, 5
    module, broken, action = exact_module(1, T, restart=s)
    is_first = torch.zeros(2, T)
    assert module.loss(broken, action, is_first, 0.05)[0].item() > 1.0
    is_first[:, s] = 1
    assert module.loss(broken, action, is_first, 0.05)[0].item() < 1e-20


def test_shadow_loss_mean_over_valid_pairs() -> None:
    torch.manual_seed(0)
    module = ShadowTransition(phys_dim=16, act_dim=A).double()
    deter = torch.randn(2, 6, 24, dtype=torch.float64)
    action = torch.randn(2, 6, A, dtype=torch.float64)
    is_first = torch.zeros(2, 6)
    is_first[1, 4] = 1
    loss, stats = module.loss(deter, action, is_first, 0.05)
    errors = []
    for b in range(2):
        for t in range(5):
            if is_first[b, t + 1] == 0:
                x = module.project(deter[b, t : t + 1])
                target = module.project(deter[b, t + 1 : t + 2])
                pred = module.predict(x, scale_action(action[b, t + 1 : t + 2]), 0.05)
                errors.append((pred - target).pow(2).sum())
    torch.testing.assert_close(loss, torch.stack(errors).mean())
    assert len(errors) == 2 * 5 - 1
    torch.testing.assert_close(stats["w_proj_norm"], module.proj.weight.norm())


@pytest.mark.parametrize("grad_into_rssm", [False, True])
def test_shadow_loss_gradient_into_deter_only_with_switch(grad_into_rssm: bool) -> None:
    torch.manual_seed(0)
    module = ShadowTransition(phys_dim=16, act_dim=A)
    deter = torch.randn(2, 8, 64, requires_grad=True)
    action = torch.randn(2, 8, A)
    loss, _ = module.loss(deter, action, torch.zeros(2, 8), 0.05, grad_into_rssm=grad_into_rssm)
    loss.backward()
    if grad_into_rssm:
        assert deter.grad is not None and deter.grad[:, :-1, :16].abs().sum() > 0
        # the target side stays under stop-gradient, and h^env never enters
        assert deter.grad[:, -1].abs().sum() == 0 and deter.grad[..., 16:].abs().sum() == 0
    else:
        assert deter.grad is None
    for name, parameter in module.named_parameters():
        assert parameter.grad is not None and parameter.grad.abs().sum() > 0, name


def test_shadow_loss_is_fp32_under_autocast() -> None:
    module = ShadowTransition(phys_dim=16, act_dim=A)
    deter = torch.randn(2, 6, 32).bfloat16()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss, _ = module.loss(deter, torch.randn(2, 6, A), torch.zeros(2, 6), 0.05)
    assert loss.dtype == torch.float32


def test_scale_action_clips_with_stopped_divisor() -> None:
    action = torch.tensor([0.5, -3.0, 2.0], requires_grad=True)
    scaled = scale_action(action)
    torch.testing.assert_close(scaled, torch.tensor([0.5, -1.0, 1.0]))
    scaled.sum().backward()
    torch.testing.assert_close(action.grad, torch.tensor([1.0, 1 / 3, 0.5]))
