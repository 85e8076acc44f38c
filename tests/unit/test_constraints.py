"""Properties of the stage-2 constraints and the dual ascent (docs/methods/ph_dreamer.md §4)."""

from __future__ import annotations

import torch

from phbench.ph.constraints import DualAscent, energy_constraints
from phbench.ph.energy_model import EnergyModel, JointSpec

SPEC = JointSpec(("slide", "slide", "hinge", "hinge"), rootx=0)
A, DT = 2, 0.05


def setup(seed: int = 0, n: int = 5) -> tuple[EnergyModel, torch.Tensor, torch.Tensor]:
    torch.manual_seed(seed)
    model = EnergyModel(SPEC, A, hidden=16, tcn_channels=8, action_hidden=8).double()
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.normal_(0.0, 0.4)
    history = (0.1 * torch.randn(n, 4, SPEC.dim, dtype=torch.float64)).cumsum(1)
    action = torch.randn(n, A, dtype=torch.float64, requires_grad=True)
    return model, history, action


def energy_gradient(model: EnergyModel, history: torch.Tensor, action: torch.Tensor):
    """Per-sample `grad_a Hhat` (N, A), graph kept."""
    with torch.enable_grad():
        action = action if action.requires_grad else action.detach().requires_grad_(True)
        energy_next = model.step(history, action, DT)[1]
        return torch.autograd.grad(energy_next.sum(), action, create_graph=True)[0]


def test_c_energy_matches_per_sample_autograd() -> None:
    model, history, action = setup(0)
    c_energy, _ = energy_constraints(model, history, action, DT)
    direct = []
    for i in range(len(action)):  # one sample at a time: no reliance on batch independence
        single = action[i : i + 1].detach().requires_grad_(True)
        energy_next = model.step(history[i : i + 1], single, DT)[1]
        (grad,) = torch.autograd.grad(energy_next.sum(), single)
        direct.append((grad * single).sum() ** 2)
    torch.testing.assert_close(c_energy, torch.stack(direct).mean())
    assert c_energy > 1e-6


def test_c_smooth_matches_finite_difference_hvp() -> None:
    model, history, action = setup(1)
    _, c_smooth = energy_constraints(model, history, action, DT)
    step, a = 1e-5, action.detach()
    grad_plus = energy_gradient(model, history, a + step * a).detach()
    grad_minus = energy_gradient(model, history, a - step * a).detach()
    hvp = (grad_plus - grad_minus) / (2 * step)  # (grad^2 Hhat) a by central differences
    torch.testing.assert_close(c_smooth, (a * hvp).sum(-1).mean(), atol=1e-7, rtol=1e-5)
    assert c_smooth.abs() > 1e-6


def test_c_smooth_matches_per_sample_hessian() -> None:
    model, history, action = setup(2, n=3)
    _, c_smooth = energy_constraints(model, history, action, DT)
    quadratic = []
    for i in range(len(action)):
        hessian = torch.autograd.functional.hessian(
            lambda a, i=i: model.step(history[i : i + 1], a.unsqueeze(0), DT)[1].sum(),
            action[i].detach(),
        )
        quadratic.append(action[i].detach() @ hessian @ action[i].detach())
    torch.testing.assert_close(c_smooth, torch.stack(quadratic).mean())


def test_constraint_gradients_are_total_derivatives() -> None:
    """With the HVP cotangent attached, d C / d a matches central differences of C itself."""
    model, history, action = setup(3, n=3)
    c_energy, c_smooth = energy_constraints(model, history, action, DT)
    grad_e, grad_s = (
        torch.autograd.grad(c, action, retain_graph=True)[0] for c in (c_energy, c_smooth)
    )
    step = 1e-5
    for i, j in ((0, 0), (1, 1), (2, 0)):
        shift = torch.zeros_like(action)
        shift[i, j] = step
        plus = energy_constraints(model, history, action.detach() + shift, DT)
        minus = energy_constraints(model, history, action.detach() - shift, DT)
        numeric_e = (plus[0] - minus[0]) / (2 * step)
        numeric_s = (plus[1] - minus[1]) / (2 * step)
        torch.testing.assert_close(grad_e[i, j], numeric_e.detach(), atol=1e-7, rtol=1e-4)
        torch.testing.assert_close(grad_s[i, j], numeric_s.detach(), atol=1e-7, rtol=1e-4)


def test_constraints_leave_frozen_model_untouched() -> None:
    model, history, action = setup(4)
    model.requires_grad_(False)
    c_energy, c_smooth = energy_constraints(model, history, action, DT)
    (c_energy + c_smooth).backward()
    assert action.grad is not None and action.grad.abs().sum() > 0
    assert all(parameter.grad is None for parameter in model.parameters())


def test_calibration_keeps_multipliers_at_zero() -> None:
    dual = DualAscent(calibration_updates=5)
    values = [(2.0, -1.0), (4.0, -3.0), (3.0, -2.0), (1.0, -2.0), (5.0, -2.0)]
    for c_e, c_s in values:
        c_energy = torch.tensor(c_e, requires_grad=True)
        penalty, stats = dual.penalty(c_energy, torch.tensor(c_s))
        assert penalty.item() == 0.0 and stats["calibrating"] == 1
        dual.step(torch.tensor(c_e), torch.tensor(c_s))
        assert dual.lambda_energy == 0 and dual.lambda_smooth == 0
    assert not dual.calibrating
    torch.testing.assert_close(dual.mean_energy, torch.tensor(3.0))
    torch.testing.assert_close(dual.mean_smooth, torch.tensor(-2.0))


def test_end_calibration_needs_one_update_and_persists() -> None:
    dual = DualAscent(calibration_updates=1000)
    dual.end_calibration()
    assert dual.calibrating  # no mean recorded yet
    dual.step(torch.tensor(2.0), torch.tensor(-1.0))
    dual.end_calibration()
    assert not dual.calibrating
    restored = DualAscent(calibration_updates=1000)
    restored.load_state_dict(dual.state_dict())
    assert not restored.calibrating


def test_dual_ascent_raises_while_violated_and_never_negative() -> None:
    dual = DualAscent(calibration_updates=2)
    for _ in range(2):
        dual.step(torch.tensor(10.0), torch.tensor(-4.0))
    # eps_e = 1 - 0.1 on C / 10; eps_s = -1 - 0.1 on C / 4
    previous = dual.lambda_energy.clone(), dual.lambda_smooth.clone()
    for _ in range(20):  # both at their calibration means: above the 10% improvement asked
        dual.step(torch.tensor(10.0), torch.tensor(-4.0))
        assert dual.lambda_energy > previous[0] and dual.lambda_smooth > previous[1]
        previous = dual.lambda_energy.clone(), dual.lambda_smooth.clone()
    torch.testing.assert_close(dual.lambda_energy, torch.tensor(20 * 0.01 * 0.1))
    for _ in range(100):  # both constraints satisfied by far: multipliers shrink to 0, not below
        dual.step(torch.tensor(0.0), torch.tensor(-40.0))
        assert dual.lambda_energy >= 0 and dual.lambda_smooth >= 0
    assert dual.lambda_energy == 0 and dual.lambda_smooth == 0


def test_penalty_is_linear_in_violation_without_hinge() -> None:
    dual = DualAscent(calibration_updates=1)
    dual.step(torch.tensor(2.0), torch.tensor(1.0))
    dual.lambda_energy.fill_(0.5)
    dual.lambda_smooth.fill_(0.25)
    c_energy = torch.tensor(1.0, requires_grad=True)  # satisfied: the term is negative
    c_smooth = torch.tensor(3.0, requires_grad=True)
    penalty, stats = dual.penalty(c_energy, c_smooth)
    expected = 0.5 * (1.0 / 2.0 - 0.9) + 0.25 * (3.0 / 1.0 - 0.9)
    torch.testing.assert_close(penalty, torch.tensor(expected))
    penalty.backward()
    torch.testing.assert_close(c_energy.grad, torch.tensor(0.5 / 2.0))
    assert stats["margin_energy"] < 0 < stats["margin_smooth"]


def test_dual_state_round_trips_through_state_dict() -> None:
    dual = DualAscent(calibration_updates=1)
    dual.step(torch.tensor(2.0), torch.tensor(-1.0))
    dual.step(torch.tensor(3.0), torch.tensor(-0.5))
    restored = DualAscent(calibration_updates=1)
    restored.load_state_dict(dual.state_dict())
    for key, value in dual.state_dict().items():
        torch.testing.assert_close(restored.state_dict()[key], value)
    assert not restored.calibrating and restored.lambda_energy > 0
