"""The paper's UDF recipe (Sec. 3.2, Table A1) in PyTorch: the reference that vger_jax's fit
is timed against.

Same maths as ``vger_jax/udf/{siren,sampling,targets,train,config}.py``:

* SIREN 3 x 256, ω0 = 25, the reference initialisation (first layer W ~ U(±1/n_in), later
  W ~ U(±√(6/n_in)/ω0), biases U(±1/√n_in)), read-out ``abs`` (vger_jax's default) or ``linear``;
* per step: surface batch B_s from a per-epoch permutation of P (|P| = 10 000, |B_s| = 5000),
  one query per surface point q = p + σ ε, log σ ~ U(log 0.0025, log 0.1);
* exact targets d(q) = min_p |q − p|, two ways (``train(targets=...)``): ``"fast"`` (the
  headline), candidates ranked by the |p|² − 2q·p expansion on the matmul units and their
  distances recomputed by direct differences (``nearest_distance_fast``: the expansion's own
  values lose the small distances, PAPER_NOTES §5, so they only choose); ``"cdist_direct"``,
  ``torch.cdist`` with direct differences (``compute_mode="donot_use_mm_for_euclid_dist"``),
  exact too but unfused in PyTorch 2.11, where it took most of the step (the 2026-12-15 run);
* L = MSE(f(q), d) + 0.5 mean |f(p)| + 0.1 mean (|∇f(q)| − 1)², Adam, learning rates
  3e-4, 1e-4, 5e-5, 1e-5 for equal shares of 16 000 steps.

The random streams are PyTorch's, not jax's: the batches differ, their distribution does not.
Modes (``make_step``):

* ``eager``: autograd with ``create_graph=True`` for ∇f, then ``loss.backward()``;
* ``compile``: the eager step's loss under ``torch.compile`` (AOTAutograd has to differentiate
  a graph that already contains a backward: "double backward" — expected to fail, recorded);
* ``func``: ∇f by ``torch.func.vmap(torch.func.grad(f))`` and the parameter gradient by
  ``torch.func.grad`` of the whole loss (grad of grad, no autograd tape), eager;
* ``func_compile``: the ``func`` step's gradient function under ``torch.compile``;
* ``func_compile_cudagraphs``: the same with ``mode="reduce-overhead"`` (CUDA graphs: one
  launch for the whole gradient, the launch overhead an eager step pays per kernel gone).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import torch


class Siren(torch.nn.Module):
    """f: (N, 3) -> (N,). Parameter names mirror flax's: sine_{i}.weight (out, in) = kernel.T."""

    def __init__(
        self,
        hidden_layers: int = 3,
        width: int = 256,
        omega0: float = 25.0,
        output: str = "abs",
        in_dim: int = 3,
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        if output not in ("abs", "linear"):
            raise ValueError(f"output must be 'abs' or 'linear', got {output!r}")
        self.omega0, self.output = float(omega0), output
        dims = [in_dim] + [width] * hidden_layers
        self.sines = torch.nn.ModuleList(torch.nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.readout = torch.nn.Linear(width, 1)
        with torch.no_grad():
            for i, layer in enumerate(self.sines):
                n_in = layer.in_features
                bound = 1.0 / n_in if i == 0 else math.sqrt(6.0 / n_in) / omega0
                layer.weight.uniform_(-bound, bound, generator=generator)
                layer.bias.uniform_(-1 / math.sqrt(n_in), 1 / math.sqrt(n_in), generator=generator)
            self.readout.weight.uniform_(
                -math.sqrt(6.0 / width) / omega0, math.sqrt(6.0 / width) / omega0, generator=generator
            )
            self.readout.bias.uniform_(-1 / math.sqrt(width), 1 / math.sqrt(width), generator=generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = x
        for layer in self.sines:
            h = torch.sin(self.omega0 * layer(h))
        out = self.readout(h)[..., 0]
        return out.abs() if self.output == "abs" else out

    # --- parameter exchange with vger_jax (flax) ---
    def load_flax(self, params: dict) -> Siren:
        """Copies flax SIREN params ({'sine_i': {'kernel', 'bias'}, 'readout': ...}) in."""
        import numpy as np

        with torch.no_grad():
            for i, layer in enumerate(self.sines):
                layer.weight.copy_(torch.as_tensor(np.asarray(params[f"sine_{i}"]["kernel"]).T.copy()))
                layer.bias.copy_(torch.as_tensor(np.array(params[f"sine_{i}"]["bias"])))
            self.readout.weight.copy_(torch.as_tensor(np.asarray(params["readout"]["kernel"]).T.copy()))
            self.readout.bias.copy_(torch.as_tensor(np.array(params["readout"]["bias"])))
        return self

    def to_flax(self) -> dict:
        """The parameters as a flax SIREN params dict of NumPy arrays."""
        out = {
            f"sine_{i}": {
                "kernel": layer.weight.detach().cpu().numpy().T.copy(),
                "bias": layer.bias.detach().cpu().numpy().copy(),
            }
            for i, layer in enumerate(self.sines)
        }
        out["readout"] = {
            "kernel": self.readout.weight.detach().cpu().numpy().T.copy(),
            "bias": self.readout.bias.detach().cpu().numpy().copy(),
        }
        return out


def nearest_distance(queries: torch.Tensor, points: torch.Tensor, block: int = 8192) -> torch.Tensor:
    """min_p |q − p| (Q,) by torch.cdist with direct differences, in blocks of queries.

    Exact, but in PyTorch 2.11 this path is unfused (and took most of the recipe's step on an
    H100); ``nearest_distance_fast`` is the reference's headline target computation."""
    out = []
    for i in range(0, queries.shape[0], block):
        d = torch.cdist(queries[i : i + block], points, compute_mode="donot_use_mm_for_euclid_dist")
        out.append(d.min(dim=1).values)
    return torch.cat(out)


def nearest_distance_fast(
    queries: torch.Tensor, points: torch.Tensor, block: int = 8192, candidates: int = 4
) -> torch.Tensor:
    """min_p |q − p| (Q,): candidates by the matmul expansion, the distance by direct differences.

    Per block of queries, s_j = |p_j|² − 2 q·p_j (one ``addmm``; |q|² is the same for every j of
    a row, so it does not change the ranking) ranks the points; the ``candidates`` smallest are
    gathered and their distances recomputed exactly as |q − p_j| (direct differences), and the
    least of those is returned. The expansion only chooses: its float32 rounding (~1e-6 in s
    for points in [-1, 1]³, with TF32 off) can swap points whose squared distances differ by
    less than that, and the true nearest point is among the candidates unless ``candidates``
    others lie that close, so the value is the exact float32 distance to the nearest point
    (checked against a float64 brute force in tests/test_benchmarks_reference.py). Same class
    as a blocked brute force: O(Q·N) work, but on the matmul units.
    """
    if candidates < 1:
        raise ValueError(f"candidates must be >= 1, got {candidates}")
    k = min(candidates, points.shape[0])
    p_sq = (points * points).sum(-1)
    out = []
    for i in range(0, queries.shape[0], block):
        q = queries[i : i + block]
        score = torch.addmm(p_sq[None, :], q, points.T, alpha=-2.0)  # (b, N): |p|² − 2 q·p
        idx = score.argmin(dim=1, keepdim=True) if k == 1 else score.topk(k, dim=1, largest=False).indices
        diff = q[:, None, :] - points[idx]  # (b, k, 3)
        out.append((diff * diff).sum(-1).min(dim=1).values.sqrt())
    return torch.cat(out)


TARGETS = {"fast": nearest_distance_fast, "cdist_direct": nearest_distance}


class Sampler:
    """The recipe's batches: per-epoch permutation slices of P and log-uniform noisy queries."""

    def __init__(
        self,
        points: torch.Tensor,
        surface_batch: int = 5000,
        sigma_min: float = 0.0025,
        sigma_max: float = 0.1,
        seed: int = 0,
    ):
        self.points, self.batch = points, surface_batch
        self.steps_per_epoch = max(1, points.shape[0] // surface_batch)
        self.log_lo, self.log_hi = math.log(sigma_min), math.log(sigma_max)
        self.gen = torch.Generator(device=points.device).manual_seed(seed)
        self.perm = None

    def __call__(self, step: int) -> tuple[torch.Tensor, torch.Tensor]:
        n = self.points.shape[0]
        if n < self.batch:
            idx = torch.randint(0, n, (self.batch,), generator=self.gen, device=self.points.device)
        else:
            within = step % self.steps_per_epoch
            if within == 0 or self.perm is None:
                self.perm = torch.randperm(n, generator=self.gen, device=self.points.device)
            idx = self.perm[within * self.batch : (within + 1) * self.batch]
        surface = self.points[idx]
        u = torch.rand((surface.shape[0], 1), generator=self.gen, device=surface.device, dtype=surface.dtype)
        sigma = torch.exp(self.log_lo + (self.log_hi - self.log_lo) * u)
        eps = torch.randn(surface.shape, generator=self.gen, device=surface.device, dtype=surface.dtype)
        return surface, surface + sigma * eps


def _safe_norm(g: torch.Tensor) -> torch.Tensor:
    # vger_jax's safe_norm: exact above 1e-12, 0 (with zero gradient) below.
    sq = (g * g).sum(-1)
    pos = sq > 1e-24
    return torch.where(pos, torch.sqrt(torch.where(pos, sq, torch.ones_like(sq))), torch.zeros_like(sq))


def loss_terms(
    model: Siren,
    surface: torch.Tensor,
    queries: torch.Tensor,
    targets: torch.Tensor,
    alpha_surf: float = 0.5,
    alpha_eik: float = 0.1,
    create_graph: bool = True,
) -> torch.Tensor:
    """(L, L_fit, L_surf, L_eik) as a (4,) tensor, autograd route (∇f with create_graph)."""
    q = queries.detach().requires_grad_(True)
    f_q = model(q)
    (grad_q,) = torch.autograd.grad(f_q.sum(), q, create_graph=create_graph)
    f_s = model(surface)
    l_fit = ((f_q - targets) ** 2).mean()
    l_surf = f_s.abs().mean()
    l_eik = ((_safe_norm(grad_q) - 1.0) ** 2).mean()
    loss = l_fit + alpha_surf * l_surf + alpha_eik * l_eik
    return torch.stack([loss, l_fit, l_surf, l_eik])


def functional_loss(model: Siren, alpha_surf: float = 0.5, alpha_eik: float = 0.1) -> Callable:
    """loss(params dict, surface, queries, targets) -> ((), (4,)) through torch.func only."""
    from torch.func import functional_call, grad, vmap

    def f(params, x):
        return functional_call(model, params, (x,))

    def f_single(params, x):
        return f(params, x[None])[0]

    def loss(params, surface, queries, targets):
        f_q = f(params, queries)
        grad_q = vmap(grad(f_single, argnums=1), in_dims=(None, 0))(params, queries)
        f_s = f(params, surface)
        l_fit = ((f_q - targets) ** 2).mean()
        l_surf = f_s.abs().mean()
        l_eik = ((_safe_norm(grad_q) - 1.0) ** 2).mean()
        total = l_fit + alpha_surf * l_surf + alpha_eik * l_eik
        return total, torch.stack([total, l_fit, l_surf, l_eik]).detach()

    return loss


def lr_at(step: int, total: int, lrs=(3e-4, 1e-4, 5e-5, 1e-5)) -> float:
    """Piecewise-constant rate; boundaries at round(total·i/n), as vger_jax's lr_boundaries."""
    bounds = [int(round(total * i / len(lrs))) for i in range(1, len(lrs))]
    return lrs[sum(step >= b for b in bounds)]


def make_step(
    model: Siren, optimizer: torch.optim.Optimizer, mode: str, alpha_surf: float = 0.5, alpha_eik: float = 0.1
) -> Callable:
    """step(surface, queries, targets) -> losses (4,) tensor, one Adam step; see the module doc."""
    if mode in ("eager", "compile"):
        terms = lambda s, q, t: loss_terms(model, s, q, t, alpha_surf, alpha_eik)
        if mode == "compile":
            terms = torch.compile(terms)

        def step(surface, queries, targets):
            optimizer.zero_grad(set_to_none=True)
            losses = terms(surface, queries, targets)
            losses[0].backward()
            optimizer.step()
            return losses.detach()

        return step
    if mode in ("func", "func_compile", "func_compile_cudagraphs"):
        from torch.func import grad

        names = [n for n, _ in model.named_parameters()]
        params = dict(model.named_parameters())
        grad_fn = grad(functional_loss(model, alpha_surf, alpha_eik), has_aux=True)
        graphs = mode == "func_compile_cudagraphs"
        if mode == "func_compile":
            grad_fn = torch.compile(grad_fn)
        elif mode == "func_compile_cudagraphs":
            grad_fn = torch.compile(grad_fn, mode="reduce-overhead")

        def step(surface, queries, targets):
            detached = {n: p.detach() for n, p in params.items()}
            grads, losses = grad_fn(detached, surface, queries, targets)
            for n in names:  # CUDA graphs reuse their output buffers at the next replay: copy
                params[n].grad = grads[n].clone() if graphs else grads[n]
            optimizer.step()
            return losses.clone()

        return step
    raise ValueError(f"mode must be eager, compile, func, func_compile or func_compile_cudagraphs, got {mode!r}")


def sync(device) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def train(
    points: torch.Tensor,
    *,
    mode: str = "eager",
    steps: int = 16000,
    surface_batch: int = 5000,
    hidden_layers: int = 3,
    width: int = 256,
    omega0: float = 25.0,
    output: str = "abs",
    seed: int = 0,
    warmup_steps: int = 3,
    time_budget_s: float | None = None,
    progress_every: int = 0,
    targets: str = "fast",
    candidates: int = 4,
    adam_fused: bool | None = None,
) -> dict:
    """Runs the recipe on normalised points (N, 3) (their device and dtype). Returns the model,
    the loss history, and timings: ``first_steps_s`` (the first ``warmup_steps`` steps, where
    torch.compile compiles), ``train_s`` and ``steps_per_s`` over the steps after them.

    ``targets``: ``"fast"`` (``nearest_distance_fast`` with ``candidates``) or
    ``"cdist_direct"`` (``nearest_distance``). ``adam_fused``: ``torch.optim.Adam(fused=...)``
    (one kernel for every parameter's update); default on for CUDA tensors.

    ``time_budget_s``: stop early (recorded as ``steps_run`` < ``steps``) once the timed part
    has run this long; the rate is then over the steps run.
    """
    device = points.device
    gen = torch.Generator(device="cpu").manual_seed(seed)
    model = Siren(hidden_layers, width, omega0, output, generator=gen).to(device=device, dtype=points.dtype)
    if targets not in TARGETS:
        raise ValueError(f"targets must be one of {sorted(TARGETS)}, got {targets!r}")
    if adam_fused is None:
        adam_fused = device.type == "cuda"
    optimizer = torch.optim.Adam(model.parameters(), lr=lr_at(0, steps), fused=bool(adam_fused))
    step_fn = make_step(model, optimizer, mode)
    target_fn = (
        (lambda q: nearest_distance_fast(q, points, candidates=candidates))
        if targets == "fast"
        else (lambda q: nearest_distance(q, points))
    )
    sampler = Sampler(points, surface_batch, seed=seed)
    history = []
    sync(device)
    t0 = time.perf_counter()
    first_s = None
    timed_from = None
    run = 0
    for step in range(steps):
        for g in optimizer.param_groups:
            g["lr"] = lr_at(step, steps)
        surface, queries = sampler(step)
        history.append(step_fn(surface, queries, target_fn(queries)))
        run = step + 1
        if step + 1 == warmup_steps:
            sync(device)
            first_s = time.perf_counter() - t0
            timed_from = time.perf_counter()
        if timed_from is not None and time_budget_s is not None and (step + 1) % 50 == 0:
            sync(device)
            if time.perf_counter() - timed_from > time_budget_s:
                break
        if progress_every and (step + 1) % progress_every == 0:
            print(f"    torch {mode}: step {step + 1}/{steps}", flush=True)
    sync(device)
    end = time.perf_counter()
    if timed_from is None:  # fewer steps than the warm-up
        first_s, timed_from = end - t0, end
    timed_steps = run - min(warmup_steps, run)
    train_s = end - timed_from
    hist = torch.stack(history).cpu().numpy() if history else None
    return {
        "model": model,
        "history": hist,
        "steps_run": run,
        "first_steps_s": first_s,
        "warmup_steps": min(warmup_steps, run),
        "train_s": train_s,
        "steps_per_s": timed_steps / train_s if train_s > 0 and timed_steps else None,
        "targets": targets,
        "candidates": candidates if targets == "fast" else None,
        "adam_fused": bool(adam_fused),
    }
