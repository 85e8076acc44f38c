"""Math properties of the shared backbone (docs/backbone.md)."""

from __future__ import annotations

import copy

import pytest
import torch

from phbench.behavior import ActorCritic, ReturnNormalizer, lambda_returns
from phbench.nets.dists import BoundedNormal, TwoHot, symexp, symlog
from phbench.nets.encoder import ConvEncoder
from phbench.nets.layers import ChannelRMSNorm, compile_channel_norms
from phbench.nets.rssm import RSSM, categorical_kl, scale_action
from phbench.objectives import barlow_twins_loss
from phbench.optim import LaProp, adaptive_clip_


def test_symlog_symexp_invert() -> None:
    x = torch.tensor([-1e6, -3.5, -1e-3, 0.0, 2e-4, 7.0, 4e5], dtype=torch.float64)
    torch.testing.assert_close(symexp(symlog(x)), x)
    torch.testing.assert_close(symlog(symexp(x[2:5])), x[2:5])


def test_twohot_bins_symmetric_with_exact_zero() -> None:
    bins = TwoHot().bins
    assert len(bins) == 255 and bins[127] == 0
    torch.testing.assert_close(bins, -bins.flip(0))
    assert bins[-1] == pytest.approx(float(symexp(torch.tensor(20.0))), rel=1e-5)


def test_twohot_encode_decode_round_trip_and_log_prob() -> None:
    twohot = TwoHot()
    target = torch.tensor([-250.0, -1.0, 0.0, 0.3, 1.0, 17.5, 999.0])
    encoded = twohot.encode(target)  # (7, 255)
    torch.testing.assert_close(encoded.sum(-1), torch.ones(7))
    assert ((encoded > 0).sum(-1) <= 2).all()
    torch.testing.assert_close((encoded * twohot.bins).sum(-1), target)  # raw-space linear split
    # logits = log of the encoding: decode gives the target back, and log p = -H(encoding).
    logits = torch.log(encoded.clamp(min=1e-30))
    torch.testing.assert_close(twohot.mean(logits), target, rtol=1e-5, atol=1e-4)
    entropy = -(encoded * torch.log(encoded.clamp(min=1e-30))).sum(-1)
    torch.testing.assert_close(twohot.log_prob(logits, target), -entropy, rtol=1e-4, atol=1e-4)
    # Zero logits (the heads' initial output) predict exactly 0.
    assert twohot.mean(torch.zeros(3, 255)).abs().max() == 0


def test_twohot_out_of_range_goes_to_end_bin() -> None:
    twohot = TwoHot()
    encoded = twohot.encode(torch.tensor([1e12, -1e12]))
    assert encoded[0, -1] == 1 and encoded[1, 0] == 1


def test_lambda_returns_limits_and_hand_case() -> None:
    reward = torch.tensor([[0.0, 1.0, 2.0, 3.0]])
    cont = torch.tensor([[1.0, 1.0, 0.5, 1.0]])
    value = torch.tensor([[0.0, 10.0, 20.0, 30.0]])
    gamma = 0.9
    one_step = reward[:, 1:] + gamma * cont[:, 1:] * value[:, 1:]
    torch.testing.assert_close(lambda_returns(reward, cont, value, gamma, 0.0), one_step)
    # lam = 1: discounted rewards bootstrapped with the last value only.
    discounted = torch.tensor(
        [[1 + 0.9 * (2 + 0.45 * (3 + 0.9 * 30)), 2 + 0.45 * (3 + 0.9 * 30), 3 + 0.9 * 30]]
    )
    torch.testing.assert_close(lambda_returns(reward, cont, value, gamma, 1.0), discounted)
    # lam = 0.5 by hand, backwards from R_3 = v_3 = 30.
    r2 = 3 + 0.9 * (0.5 * 30 + 0.5 * 30)
    r1 = 2 + 0.45 * (0.5 * 20 + 0.5 * r2)
    r0 = 1 + 0.9 * (0.5 * 10 + 0.5 * r1)
    torch.testing.assert_close(
        lambda_returns(reward, cont, value, gamma, 0.5), torch.tensor([[r0, r1, r2]])
    )


def test_free_bits_clamp_kl_from_below() -> None:
    logits = torch.zeros(2, 4, 8, requires_grad=True)
    kl = categorical_kl(logits, logits.detach() + 1e-3 * torch.randn(2, 4, 8))
    clamped = kl.clamp(min=1.0)
    assert (clamped == 1.0).all()
    clamped.sum().backward()
    assert logits.grad.abs().max() == 0  # no gradient below the free bits


def test_kl_of_identical_logits_is_zero_and_positive_otherwise() -> None:
    logits = torch.randn(5, 3, 4)
    assert categorical_kl(logits, logits).abs().max() < 1e-6
    assert (categorical_kl(logits, torch.randn(5, 3, 4)) > 0).all()


def test_barlow_loss_zero_for_perfectly_correlated_whitened_inputs() -> None:
    # Orthogonal columns standardised over rows: C = I exactly (up to the unbiased std factor).
    n, e = 64, 8
    q, _ = torch.linalg.qr(torch.randn(n, e, dtype=torch.float64))
    x = (q - q.mean(0)) / q.std(0)
    x = torch.linalg.qr(x - x.mean(0))[0] * (n - 1) ** 0.5
    loss = barlow_twins_loss(x, x.clone(), 5e-4)
    assert float(loss) == pytest.approx(((n - 1) / n - 1) ** 2 * e, abs=1e-6)
    assert float(barlow_twins_loss(x, torch.randn(n, e, dtype=torch.float64), 5e-4)) > 1.0


def test_agc_clips_to_the_stated_ratio() -> None:
    big = torch.nn.Parameter(torch.ones(4, 4))  # ||theta|| = 4
    small = torch.nn.Parameter(torch.full((3,), 1e-6))  # norm below pmin: pmin is used
    ok = torch.nn.Parameter(torch.ones(2))
    big.grad = torch.full((4, 4), 10.0)  # ||g|| = 40 > 0.3 * 4
    small.grad = torch.ones(3)  # ||g|| = sqrt(3) > 0.3 * 1e-3
    ok.grad = torch.full((2,), 0.01)  # below the limit: untouched
    adaptive_clip_([big, small, ok], ratio=0.3, pmin=1e-3)
    assert float(big.grad.norm()) == pytest.approx(0.3 * 4.0)
    assert float(small.grad.norm()) == pytest.approx(0.3 * 1e-3)
    torch.testing.assert_close(ok.grad, torch.full((2,), 0.01))


def test_laprop_steps_match_hand_computation() -> None:
    lr, b1, b2, eps, warmup = 0.1, 0.9, 0.999, 1e-20, 4
    theta = torch.nn.Parameter(torch.tensor([1.0, -2.0], dtype=torch.float64))
    opt = LaProp([theta], lr=lr, betas=(b1, b2), eps=eps, warmup=warmup)
    grads = [torch.tensor([0.5, -1.0]), torch.tensor([2.0, 0.1]), torch.tensor([-1.0, 3.0])]
    expected = theta.detach().clone()
    v = torch.zeros(2, dtype=torch.float64)
    m = torch.zeros(2, dtype=torch.float64)
    lr_ema = 0.0
    for n, g in enumerate(grads, start=1):
        g = g.double()
        lr_n = lr * min(1.0, n / warmup)  # (n - 1 + 1) / warmup
        v = b2 * v + (1 - b2) * g**2
        ghat = g / ((v / (1 - b2**n)).sqrt() + eps)
        m = b1 * m + (1 - b1) * lr_n * ghat
        lr_ema = b1 * lr_ema + (1 - b1) * lr_n
        expected = expected - m / (lr_ema / lr_n)
        theta.grad = g.clone()
        opt.step()
        torch.testing.assert_close(theta.detach(), expected)
    # The schedule survives a state_dict round trip.
    clone = LaProp([torch.nn.Parameter(theta.detach().clone())], lr=lr, warmup=warmup)
    clone.load_state_dict(opt.state_dict())
    assert clone.param_groups[0]["step"] == 3


def laprop_pair(warmup: int = 4) -> tuple[list[torch.nn.Parameter], list[LaProp]]:
    """Two LaProps on equal float64 parameters, for the host and the device-masked steps."""
    params = [torch.nn.Parameter(torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)) for _ in "ab"]
    return params, [LaProp([p], lr=0.1, warmup=warmup) for p in params]


def masked_step(opt: LaProp, found_inf: float, grad_scale: float | None = None) -> None:
    """What GradScaler.step does for an optimiser with `_step_supports_amp_scaling`."""
    opt.found_inf = torch.tensor(found_inf)
    opt.grad_scale = None if grad_scale is None else torch.tensor(grad_scale)
    opt.step()
    del opt.found_inf, opt.grad_scale


def test_laprop_masked_step_equals_the_host_step_when_nothing_overflowed() -> None:
    (host_p, dev_p), (host, dev) = laprop_pair()
    for g in ([0.5, -1.0, 2.0], [2.0, 0.1, -0.3], [-1.0, 3.0, 0.2], [0.1, 0.1, 0.1], [4.0, -2, 1]):
        host_p.grad = torch.tensor(g, dtype=torch.float64)
        dev_p.grad = 8.0 * host_p.grad  # still scaled by the loss scale: the step unscales
        host.step()
        masked_step(dev, found_inf=0.0, grad_scale=8.0)
        torch.testing.assert_close(dev_p.detach(), host_p.detach(), rtol=1e-12, atol=0)
    group = dev.param_groups[0]
    assert isinstance(group["step"], torch.Tensor)  # the counters now live on the device
    assert (float(group["step"]), float(group["skipped"])) == (5.0, 0.0)
    assert float(group["lr_ema"]) == pytest.approx(host.param_groups[0]["lr_ema"], rel=1e-12)
    assert float(dev.last_step_skipped) == 0.0


def test_laprop_masked_step_skips_on_overflow_and_the_warm_up_advances() -> None:
    """A skipped step moves nothing but the warm-up: the next taken step is the host step
    that follows one `count`ed skip (n and lr_ema unchanged, lr_n one update further)."""
    (host_p, dev_p), (host, dev) = laprop_pair(warmup=10)
    for p in (host_p, dev_p):
        p.grad = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    host.step()
    masked_step(dev, found_inf=0.0)
    before = (dev_p.detach().clone(), {k: v.clone() for k, v in dev.state[dev_p].items()})
    dev_p.grad = torch.tensor([float("inf"), float("nan"), 1.0], dtype=torch.float64)
    masked_step(dev, found_inf=1.0)
    assert torch.equal(dev_p.detach(), before[0])
    assert all(torch.equal(dev.state[dev_p][k], v) for k, v in before[1].items())
    group = dev.param_groups[0]
    assert (float(group["step"]), float(group["skipped"])) == (1.0, 1.0)
    assert float(dev.last_step_skipped) == 1.0
    host.param_groups[0]["skipped"] = 1  # the host step's view of the same history
    assert float(LaProp.scheduled_lr(group)) == pytest.approx(0.1 * 3 / 10, rel=1e-12)
    for p in (host_p, dev_p):
        p.grad = torch.tensor([2.0, 0.1, -0.3], dtype=torch.float64)
    host.step()
    masked_step(dev, found_inf=0.0)
    torch.testing.assert_close(dev_p.detach(), host_p.detach(), rtol=1e-12, atol=0)


def test_laprop_also_skip_skips_a_step_whose_gradients_are_finite() -> None:
    """The caller's flag (a non-finite loss) skips as the scaler's does."""
    (_, dev_p), (_, dev) = laprop_pair()
    start = dev_p.detach().clone()
    dev_p.grad = torch.ones(3, dtype=torch.float64)
    dev.also_skip = torch.tensor(True)
    masked_step(dev, found_inf=0.0)
    assert torch.equal(dev_p.detach(), start) and float(dev.last_step_skipped) == 1.0
    dev.also_skip = torch.tensor(False)
    masked_step(dev, found_inf=0.0)
    assert not torch.equal(dev_p.detach(), start) and float(dev.last_step_skipped) == 0.0


def test_laprop_first_step_skipped_leaves_a_fresh_optimiser() -> None:
    (_, dev_p), (_, dev) = laprop_pair()
    start = dev_p.detach().clone()
    dev_p.grad = torch.full((3,), float("inf"), dtype=torch.float64)
    masked_step(dev, found_inf=1.0)  # n = 0: the bias correction divides by zero, not kept
    assert torch.equal(dev_p.detach(), start)
    assert not dev.state[dev_p]["exp_avg"].any() and not dev.state[dev_p]["exp_avg_sq"].any()
    assert float(dev.param_groups[0]["lr_ema"]) == 0.0


def test_laprop_device_counters_survive_a_state_dict_round_trip() -> None:
    (_, dev_p), (_, dev) = laprop_pair()
    dev_p.grad = torch.ones(3, dtype=torch.float64)
    masked_step(dev, found_inf=0.0)
    masked_step(dev, found_inf=1.0)
    clone = LaProp([torch.nn.Parameter(dev_p.detach().clone())], lr=0.1, warmup=4)
    clone.load_state_dict(dev.state_dict())
    group = clone.param_groups[0]
    assert (float(group["step"]), float(group["skipped"])) == (1.0, 1.0)


def test_action_scaling_clips_with_stop_gradient_divisor() -> None:
    a = torch.tensor([0.5, -3.0], requires_grad=True)
    scaled = scale_action(a)
    torch.testing.assert_close(scaled, torch.tensor([0.5, -1.0]))
    scaled.sum().backward()
    torch.testing.assert_close(a.grad, torch.tensor([1.0, 1 / 3.0]))


def test_bounded_normal_mean_in_bounds_and_std_range() -> None:
    raw = torch.randn(100, 6) * 10
    dist = BoundedNormal(raw)
    assert dist.mean.abs().max() <= 1 and (dist.stddev >= 0.1).all() and (dist.stddev <= 1.0).all()
    assert dist.log_prob(dist.sample()).shape == (100,)


def test_return_normalizer_ema_and_floor() -> None:
    norm = ReturnNormalizer()
    scale = norm.update(torch.linspace(0, 100, 1001))
    torch.testing.assert_close(norm.quantiles, 0.01 * torch.tensor([5.0, 95.0]))
    assert float(scale) == 1.0  # 0.9 < 1: floored


def test_rssm_reset_at_is_first_matches_fresh_start() -> None:
    torch.manual_seed(0)
    rssm = RSSM(
        16,
        2,
        stoch=4,
        classes=4,
        deter=16,
        hidden=8,
        blocks=2,
        img_layers=1,
        obs_layers=1,
        unimix=0.01,
    )
    embed, action = torch.randn(1, 6, 16), torch.randn(1, 6, 2)
    is_first = torch.zeros(1, 6, dtype=torch.bool)
    is_first[0, 3] = True
    start = rssm.initial(1)
    start.deter += 5.0  # a non-zero context that the reset must erase
    post, logits = rssm.observe(embed, action, is_first, start)
    fresh, fresh_logits = rssm.observe(
        embed[:, 3:4], action[:, 3:4], is_first[:, 3:4], rssm.initial(1)
    )
    # The step at the reset is deterministic given zeros (later steps depend on samples).
    torch.testing.assert_close(post.deter[:, 3], fresh.deter[:, 0])
    torch.testing.assert_close(logits[:, 3], fresh_logits[:, 0])
    assert not torch.allclose(post.deter[:, 2], fresh.deter[:, 0])


def test_slow_critic_ema_fraction() -> None:
    ac = ActorCritic(8, 2, units=8)
    before = copy.deepcopy(ac.slow_critic.state_dict())
    with torch.no_grad():
        for p in ac.critic.parameters():
            p.add_(1.0)
    ac.update_slow_critic()
    for (name, slow), critic in zip(
        ac.slow_critic.state_dict().items(), ac.critic.state_dict().values(), strict=True
    ):
        torch.testing.assert_close(slow, 0.98 * before[name] + 0.02 * critic)


def test_compiled_channel_norm_matches_eager_in_value_and_gradient() -> None:
    """The fused kernel computes the same function: outputs and all gradients agree (fp32),
    on two stages' shapes through the one dynamic-shape kernel, channels-last input included."""
    encoder = ConvEncoder((3, 16, 16), depth=2, mults=[1, 2], kernel=3)
    compiled = copy.deepcopy(encoder)
    assert compile_channel_norms(compiled) == 2
    image = torch.randint(0, 256, (2, 3, 3, 16, 16), dtype=torch.uint8)
    outputs = []
    for net in (encoder, compiled):
        with torch.no_grad():  # non-unit norm scales, so the scale's gradient is checked too
            for norm in net.modules():
                if isinstance(norm, ChannelRMSNorm):
                    norm.scale.copy_(torch.linspace(0.5, 1.5, norm.scale.numel()))
        out = net(image)
        (out * torch.arange(out.shape[-1])).sum().backward()
        outputs.append(out)
    torch.testing.assert_close(outputs[1], outputs[0], rtol=1e-5, atol=1e-5)
    for (name, eager), fused in zip(encoder.named_parameters(), compiled.parameters(), strict=True):
        torch.testing.assert_close(fused.grad, eager.grad, rtol=1e-4, atol=1e-5, msg=name)
