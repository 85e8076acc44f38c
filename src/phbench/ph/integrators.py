"""Fixed-step integrators shared by both PH-Dreamer branches (docs/methods/ph_dreamer.md §1, §2).

One explicit step of the classical fourth-order Runge-Kutta scheme (the 1/6, 2/6, 2/6, 1/6
tableau, not the 3/8 rule). The input of a controlled system is held constant over the step
(zero-order hold): the caller closes the vector field over its input, so `field` sees only the
state. A state is a tensor (latent `x` of the implicit branch) or a tuple of tensors (`(q, p)` of
the explicit branch); every stage is built with ordinary differentiable tensor ops, so gradients
flow through the step into the state, the input and the field's parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from torch import Tensor

State = TypeVar("State", Tensor, tuple[Tensor, ...])


def _axpy(state: State, scale: float, slope: State) -> State:
    """`state + scale * slope` for a tensor or, element-wise, for a tuple of tensors."""
    if isinstance(state, Tensor):
        return state + scale * slope
    return tuple(s + scale * k for s, k in zip(state, slope, strict=True))


def rk4_step(field: Callable[[State], State], state: State, dt: float) -> State:
    """One classical RK4 step of `d state / dt = field(state)` with the input held.

    `k1 = f(s)`, `k2 = f(s + dt/2 k1)`, `k3 = f(s + dt/2 k2)`, `k4 = f(s + dt k3)`,
    `s' = s + dt/6 (k1 + 2 k2 + 2 k3 + k4)`.

    Args:
        field: the vector field, already bound to the (constant) input; it must return a value of
            the same structure and shapes as its argument.
        state: a tensor or a tuple of tensors.
        dt: the step size.

    Returns:
        The state after one step, same structure as `state`.

    Shapes:
        state (B, N) -> (B, N), or a tuple of such tensors -> the same tuple shapes.
    """
    k1 = field(state)
    k2 = field(_axpy(state, dt / 2, k1))
    k3 = field(_axpy(state, dt / 2, k2))
    k4 = field(_axpy(state, dt, k3))
    if isinstance(state, Tensor):
        return state + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return tuple(
        s + dt / 6 * (a + 2 * b + 2 * c + d)
        for s, a, b, c, d in zip(state, k1, k2, k3, k4, strict=True)
    )
