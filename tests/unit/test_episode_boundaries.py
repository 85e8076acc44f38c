"""Episode ends in a replay batch: the continue target and the replay value loss's masking.

`is_last` ends an episode (a truncation unless `is_terminal` too): no replay-value target may
bootstrap across it, and the critic is not trained at the last step itself. `is_terminal`
means no future at all: its continue target is 0 and nothing after it enters a return.
"""

from __future__ import annotations

import torch

from phbench.behavior import ActorCritic
from tests.helpers import make_agent, random_batch

B, T, F = 2, 8, 6


def replay_value_grad(ac, feat, reward, is_last, is_terminal, bootstrap) -> torch.Tensor:
    feat = feat.clone().requires_grad_(True)
    ac.replay_value_loss(feat, reward, is_last, is_terminal, bootstrap).backward()
    return feat.grad


def inputs(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, T, F, generator=g), torch.randn(B, T, generator=g) * 3


def flags(at: dict[str, int]) -> tuple[torch.Tensor, torch.Tensor]:
    is_last, is_terminal = torch.zeros(B, T, dtype=torch.bool), torch.zeros(B, T, dtype=torch.bool)
    if "last" in at:
        is_last[:, at["last"]] = True
    if "terminal" in at:
        is_last[:, at["terminal"]] = is_terminal[:, at["terminal"]] = True
    return is_last, is_terminal


def critic() -> ActorCritic:
    torch.manual_seed(0)
    ac = ActorCritic(F, 2, units=16)
    with torch.no_grad():  # a critic with non-zero outputs (the fresh one predicts exactly 0)
        for p in ac.parameters():
            p.add_(0.1 * torch.randn(p.shape))
    return ac


def test_no_replay_value_target_bootstraps_across_is_last() -> None:
    """With is_last at k, the loss's gradient on the steps before k ignores everything after k;
    without the flag it does not (so the check can fail)."""
    ac, k = critic(), 4
    feat, reward = inputs()
    bootstrap = torch.randn(B, T)
    other_reward, other_bootstrap = reward.clone(), bootstrap.clone()
    other_reward[:, k + 1 :] += 5.0
    other_bootstrap[:, k + 1 :] -= 5.0
    for mark, independent in ((True, True), (False, False)):
        is_last, is_terminal = flags({"last": k} if mark else {})
        grad = replay_value_grad(ac, feat, reward, is_last, is_terminal, bootstrap)
        other = replay_value_grad(ac, feat, other_reward, is_last, is_terminal, other_bootstrap)
        assert torch.allclose(grad[:, :k], other[:, :k]) == independent


def test_critic_is_not_trained_on_the_last_step_of_an_episode() -> None:
    ac, k = critic(), 3
    feat, reward = inputs()
    is_last, is_terminal = flags({"last": k})
    grad = replay_value_grad(ac, feat, reward, is_last, is_terminal, torch.randn(B, T))
    assert (grad[:, k] == 0).all() and (grad[:, -1] == 0).all()  # masked; no target at T-1
    others = [t for t in range(T - 1) if t != k]
    assert (grad[:, others].abs().sum(-1) > 0).all()


def test_a_terminal_step_ends_the_return_without_its_bootstrap() -> None:
    """is_terminal at k + 1: the target at k is the reward on arriving at k + 1 alone, so the
    bootstrap from k + 1 on does not matter for it; a mere truncation there keeps it."""
    ac, k = critic(), 2
    feat, reward = inputs()
    bootstrap = torch.randn(B, T)
    other_bootstrap = bootstrap.clone()
    other_bootstrap[:, k + 1 :] += 5.0
    for at, independent in (({"terminal": k + 1}, True), ({"last": k + 1}, False)):
        is_last, is_terminal = flags(at)
        grad = replay_value_grad(ac, feat, reward, is_last, is_terminal, bootstrap)
        other = replay_value_grad(ac, feat, reward, is_last, is_terminal, other_bootstrap)
        assert torch.allclose(grad[:, : k + 1], other[:, : k + 1]) == independent


def test_continue_target_is_zero_only_at_terminal_steps(walker_info) -> None:
    """The continue loss pushes the head's logit down at a terminal step and up elsewhere,
    including at a truncation (is_last without is_terminal)."""
    agent = make_agent("r2dreamer", walker_info)
    batch = random_batch(agent, walker_info)
    batch.is_last[:, 5] = batch.is_terminal[:, 5] = True
    batch.is_last[:, 9] = True  # a truncation
    with torch.no_grad():
        wm = agent.world_model_pass(batch)
    wm.feat = wm.feat.clone().requires_grad_(True)
    outputs = []

    def keep_output(module, args, out) -> None:
        out.retain_grad()
        outputs.append(out)

    hook = agent.continue_head.register_forward_hook(keep_output)
    agent.world_model_losses(batch, wm)["cont"].backward()
    hook.remove()
    (logits,) = outputs
    grad = logits.grad.squeeze(
        -1
    )  # d loss / d logit = sigmoid(logit) - target (scaled): the target's sign
    assert (grad[:, 5] > 0).all()
    keep = torch.ones(grad.shape[1], dtype=torch.bool)
    keep[5] = False
    assert (grad[:, keep] < 0).all()
