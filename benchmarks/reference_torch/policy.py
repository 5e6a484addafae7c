"""The metric policy's batched rollout in PyTorch: the reference that vger_jax's ``rollout``
is timed against.

Same maths as ``vger_jax/policy/{metric,base,rollout}.py`` (Euler):

    u = ∇f/|∇f| (0 where |∇f| <= 1e-12),  w = sigmoid(log k − 4 log(max(f, 0) + ε) − β max(f, 0))
    g = saturate(−K (x − goal), v_max) = v · tanh(|v|/v_max)/(|v|/v_max),  v = −K (x − goal)
    x' = g − w (u·g) u,   x_{t+1} = x_t + dt x'   (held still once |x − goal| <= tolerance)

k = 20, β = 100, ε = 1e-8, K = 1, v_max = 1 by default (vger_jax's PolicyConfig).
∇f comes from one autograd pass over the whole batch (``grad_mode="autograd"``) or from
``torch.func.vmap(torch.func.grad_and_value(f))`` (``"func"``, the form ``torch.compile`` can
trace). ``make_rollout(..., compile=True)`` compiles the step.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch


def _safe_norm(v: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    sq = (v * v).sum(-1)
    pos = sq > eps * eps
    return torch.where(pos, torch.sqrt(torch.where(pos, sq, torch.ones_like(sq))), torch.zeros_like(sq))


def _tanh_ratio(z: torch.Tensor) -> torch.Tensor:
    small = z < 1e-3
    zs = torch.where(small, torch.ones_like(z), z)
    return torch.where(small, 1.0 - z * z / 3.0, torch.tanh(zs) / zs)


def base_velocity(x: torch.Tensor, goal: torch.Tensor, gain: float = 1.0, max_speed: float = 1.0) -> torch.Tensor:
    v = -gain * (x - goal)
    return v * _tanh_ratio(_safe_norm(v) / max_speed)[..., None]


def modulated_velocity(
    x: torch.Tensor,
    f: torch.Tensor,
    df: torch.Tensor,
    goal: torch.Tensor,
    *,
    k: float = 20.0,
    beta: float = 100.0,
    eps: float = 1e-8,
    gain: float = 1.0,
    max_speed: float = 1.0,
) -> torch.Tensor:
    n = _safe_norm(df)[..., None]
    ok = n > 1e-12
    u = torch.where(ok, df / torch.where(ok, n, torch.ones_like(n)), torch.zeros_like(df))
    f_pos = torch.clamp(f, min=0.0)
    w = torch.sigmoid(math.log(k) - 4.0 * torch.log(f_pos + eps) - beta * f_pos)  # a Python float: no copy per step
    g = base_velocity(x, goal, gain, max_speed)
    return g - (w * (u * g).sum(-1))[..., None] * u


def value_and_grad_fn(field: Callable, grad_mode: str = "autograd") -> Callable:
    """(x (B, 3)) -> (f (B,), ∇f (B, 3)) for a batched field f: (B, 3) -> (B,)."""
    if grad_mode == "autograd":

        def vg(x):
            with torch.enable_grad():
                xr = x.detach().requires_grad_(True)
                f = field(xr)
                (df,) = torch.autograd.grad(f.sum(), xr)
            return f.detach(), df

        return vg
    if grad_mode == "func":
        from torch.func import grad_and_value, vmap

        single = grad_and_value(lambda p: field(p[None])[0])

        def vg(x):
            df, f = vmap(single)(x)
            return f, df

        return vg
    raise ValueError(f"grad_mode must be 'autograd' or 'func', got {grad_mode!r}")


def make_step(
    field: Callable,
    goal: torch.Tensor,
    *,
    dt: float = 0.01,
    goal_tolerance: float = 0.0,
    grad_mode: str = "autograd",
    compile: bool = False,
    compile_mode: str | None = None,
    **policy,
) -> Callable:
    """step(x (B, 3), done (B,) bool) -> (x_next, done_next, f(x)): one Euler step."""
    vg = value_and_grad_fn(field, grad_mode)

    def step(x, done):
        f, df = vg(x)
        v = modulated_velocity(x, f, df, goal, **policy)
        x_new = x + dt * v
        x_next = torch.where(done[..., None], x, x_new)
        done_next = done | (_safe_norm(x_next - goal) <= goal_tolerance)
        return x_next, done_next, f

    if compile:
        step = torch.compile(step, mode=compile_mode)
    return step


@torch.no_grad()
def rollout(
    step: Callable,
    start: torch.Tensor,
    steps: int,
    goal: torch.Tensor,
    goal_tolerance: float = 0.0,
    record: bool = True,
) -> dict:
    """Integrates ``steps`` Euler steps from start (B, 3); trajectories (B, T+1, 3) when
    ``record``, else only the final state (the benchmark's batched form keeps them)."""
    x = start
    done = _safe_norm(x - goal) <= goal_tolerance
    min_f = torch.full(x.shape[:1], float("inf"), dtype=x.dtype, device=x.device)
    xs = [x] if record else None
    for _ in range(steps):
        x, done, f = step(x, done)
        min_f = torch.minimum(min_f, f)
        if record:
            xs.append(x)
    return {"trajectories": torch.stack(xs, 1) if record else None, "final": x, "min_f_before_last": min_f}
