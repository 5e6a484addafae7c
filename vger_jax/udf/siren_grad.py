"""The SIREN's value and input gradient in one explicit pass, for the policy and the fit.

Everything downstream of a fitted field needs f(x) and ∇f(x) together: the metric policy
(u = ∇f/|∇f|), the arm (at every link sphere) and the eikonal term of the fit. The library
gets them from ``jax.vmap(jax.value_and_grad(f))``. This module writes the same maths as
batched matrix products (N, 3) -> (N,), (N, 3):

    z_l = ω (h_{l-1} W_l + b_l),  h_l = sin z_l          (forward, l = 1..L)
    o   = h_L w + b,  f = |o|                           (read-out)
    g_L = ω cos z_L ⊙ w ;  g_{l-1} = ω cos z_{l-1} ⊙ (g_l W_l^T) ;  ∇f = sign(o) g_1 W_1^T

FLOPs per point are those of reverse mode (one forward and one backward sweep, 2·Σ n_in·n_out
multiply-adds; ``siren_flops`` counts them). Forward mode with three tangents would be four
forward sweeps; reverse mode is the cheaper one for one output and three inputs. What the
explicit form changes is the program XLA sees: plain (N, k) x (k, n) products with the sine,
cosine and scaling next to them, one sine-cosine pair per layer from a shared range reduction
(``sincos``), and no per-point vmap of a grad to simplify away.

* ``siren_value_and_grad(params, x, ...)``: the pass itself, differentiable again (the fit
  differentiates it with respect to the parameters for the eikonal term).
* ``FusedUDF`` / ``fused_udf(udf)``: a ``UDF`` whose ``__call__`` has a custom JVP rule built on
  that pass, so ``jax.value_and_grad(field)`` — which is what ``distance_and_gradient`` in the
  policy and the arm controller call — takes the explicit path with no change to those
  modules. Parameter tangents (training through a rollout) fall back to the plain JVP.
* ``fused_udf_loss`` / ``make_fused_train_chunk``: the fit's loss and jitted chunk on the same
  pass; ``layout="concat"`` evaluates the surface and query batches as one batch of
  |B_s| + |B_q| rows (fewer, larger kernels), ``"separate"`` as two. ``fit_udf`` trains on
  the separate layout when ``UDFConfig.step == "explicit"`` (``train.step_loss``; the quick
  preset's step, measured on the 2-core CPU in BENCHMARKS.md, "UDF fit on the 2-core CPU
  (default preset)").
* ``make_fast_train_chunk``: a chunk that also computes the exact targets inside each step
  (``nearest_distance_fused``: one fused reduction; or ``nearest_distance_mm``: matmul-ranked
  candidates, exact recomputation), with the fused or the library loss; measured by
  ``experiments/gpu_all.py --part udf_fused`` before ``fit_udf`` uses it.

Numbers (float64 autodiff and finite differences as the reference): tests/test_siren_grad.py.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from vger_jax.numerics import _INV_PI, _parity_sign, _reduce, _sin_reduced, safe_norm

# cos on [-π/2, π/2]: even minimax-style polynomial (Taylor to x^12 is enough for 2e-7 there).
_C = (
    1.0,
    -0.5,
    4.1666666666666664e-02,
    -1.3888888888888889e-03,
    2.4801587301587302e-05,
    -2.7557319223985893e-07,
    2.0876756987868100e-09,
)


def _cos_reduced(r: jax.Array) -> jax.Array:
    r2 = r * r
    p = _C[-1]
    for c in reversed(_C[:-1]):
        p = p * r2 + c
    return p  # pyright: ignore[reportReturnType]  (r is an array, so p is one)


@jax.custom_jvp
def sincos(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(sin x, cos x) from one range reduction for float32 (|x| < 1e4: abs. error < 3e-7);
    jnp.sin, jnp.cos for other dtypes. Differentiable to any order."""
    if x.dtype != jnp.float32:
        return jnp.sin(x), jnp.cos(x)
    k = jnp.round(x * _INV_PI)
    r = _reduce(x, k)
    s = _parity_sign(k)
    return s * _sin_reduced(r), s * _cos_reduced(r)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * t, -s * t)


def siren_layers(params: dict) -> tuple[list[tuple[jax.Array, jax.Array]], tuple[jax.Array, jax.Array]]:
    """([(W (n_in, n), b (n,)) per sine layer], (w (width, 1), b (1,))) from flax SIREN params."""
    hidden = []
    i = 0
    while f"sine_{i}" in params:
        hidden.append((params[f"sine_{i}"]["kernel"], params[f"sine_{i}"]["bias"]))
        i += 1
    if not hidden or "readout" not in params:
        raise ValueError(f"not SIREN parameters (keys {sorted(params)}): expected sine_0.. and readout")
    return hidden, (params["readout"]["kernel"], params["readout"]["bias"])


def _dot(a, b, precision):
    return jnp.matmul(a, b, precision=precision)


def siren_forward(
    params: dict, x: jax.Array, *, omega0: float = 25.0, output: str = "abs", precision: str | None = "highest"
) -> jax.Array:
    """f (...) at x (..., 3): the same function as ``Siren`` (``sincos`` in place of fast_sin)."""
    hidden, (w, b) = siren_layers(params)
    h = x
    for W, bias in hidden:
        h, _ = sincos(omega0 * (_dot(h, W, precision) + bias))
    o = (_dot(h, w, precision) + b)[..., 0]
    return jnp.abs(o) if output == "abs" else o


def siren_value_and_grad(
    params: dict, x: jax.Array, *, omega0: float = 25.0, output: str = "abs", precision: str | None = "highest"
) -> tuple[jax.Array, jax.Array]:
    """(f (...), ∇ₓf (..., 3)) at x (..., 3) in one forward and one backward sweep.

    At o = 0 (the read-out's zero set) the "abs" gradient is 0, as jax's ``abs`` gives.
    """
    hidden, (w, b) = siren_layers(params)
    h = x
    cosines = []
    for W, bias in hidden:
        h, c = sincos(omega0 * (_dot(h, W, precision) + bias))
        cosines.append(c)
    o = (_dot(h, w, precision) + b)[..., 0]
    g = omega0 * cosines[-1] * w[:, 0]
    for layer in range(len(hidden) - 1, 0, -1):
        g = omega0 * cosines[layer - 1] * _dot(g, hidden[layer][0].T, precision)
    grad = _dot(g, hidden[0][0].T, precision)
    if output == "abs":
        return jnp.abs(o), jnp.sign(o)[..., None] * grad
    return o, grad


def siren_flops(in_dim: int = 3, width: int = 256, hidden_layers: int = 3, *, with_gradient: bool = True) -> dict:
    """FLOPs per point of the SIREN (value, or value + input gradient by reverse mode).

    matmul: 2 FLOPs a multiply-add. elementwise: bias, ω scale per unit in the forward; the
    backward's two products (ω cos ⊙ ·) per unit; the sine and cosine themselves are counted
    separately (``trig_evaluations``), since their cost in FLOPs depends on the implementation.
    """
    dims = [in_dim] + [width] * hidden_layers
    macs = sum(a * b for a, b in zip(dims[:-1], dims[1:])) + width  # sine layers + read-out
    units = width * hidden_layers
    fwd_matmul, fwd_elem = 2 * macs, 2 * units + 1
    out = {"forward_matmul_flops": fwd_matmul, "forward_elementwise_flops": fwd_elem, "trig_evaluations": units}
    if with_gradient:
        # backward: read-out weight into layer L (units), then (L-1) width×width and the
        # width×in_dim product; two elementwise products per unit.
        bwd_macs = sum(a * b for a, b in zip(dims[:-1], dims[1:]))
        out.update(
            {
                "backward_matmul_flops": 2 * bwd_macs,
                "backward_elementwise_flops": 2 * units + in_dim,
                "trig_evaluations": 2 * units,
            }
        )
    out["matmul_flops"] = out["forward_matmul_flops"] + out.get("backward_matmul_flops", 0)
    out["total_flops_excluding_trig"] = (
        out["matmul_flops"] + out["forward_elementwise_flops"] + out.get("backward_elementwise_flops", 0)
    )
    return out


# --- the field with the explicit pass behind its JVP ------------------------------------


def _fused_normalized_impl(omega0: float, output: str, precision, params, xn):
    return siren_forward(params, xn, omega0=omega0, output=output, precision=precision)


_fused_normalized = jax.custom_jvp(_fused_normalized_impl, nondiff_argnums=(0, 1, 2))


def _fused_normalized_jvp(omega0, output, precision, primals, tangents):
    params, xn = primals
    t_params, t_x = tangents
    f, grad = siren_value_and_grad(params, xn, omega0=omega0, output=output, precision=precision)
    zero = jax.custom_derivatives.SymbolicZero
    t_out = jnp.zeros_like(f) if isinstance(t_x, zero) else jnp.sum(grad * t_x, -1)
    if any(
        not isinstance(t, jax.custom_derivatives.SymbolicZero)
        for t in jax.tree.leaves(t_params, is_leaf=lambda t: isinstance(t, jax.custom_derivatives.SymbolicZero))
    ):
        # Differentiating with respect to the parameters too (e.g. a loss of a rollout):
        # the plain JVP of the forward in the parameters, x held fixed.
        t_params = jax.tree.map(
            lambda p, t: jnp.zeros_like(p) if isinstance(t, jax.custom_derivatives.SymbolicZero) else t,
            params,
            t_params,
            is_leaf=lambda t: isinstance(t, jax.custom_derivatives.SymbolicZero),
        )
        _, t_p_out = jax.jvp(
            lambda p: siren_forward(p, xn, omega0=omega0, output=output, precision=precision), (params,), (t_params,)
        )
        t_out = t_out + t_p_out
    return f, t_out


_fused_normalized.defjvp(_fused_normalized_jvp, symbolic_zeros=True)


def fused_siren_apply(config, params: dict, xn: jax.Array) -> jax.Array:
    """The SIREN that ``config`` (a ``UDFConfig``) describes at normalised points xn (..., 3),
    with the explicit pass behind its JVP: a drop-in for ``siren_for(config).apply({"params":
    params}, xn)`` (the hook for ``UDF.normalized``)."""
    return _fused_normalized(float(config.omega0), config.output, config.matmul_precision, params, xn)


@struct.dataclass
class FusedUDF:
    """A ``UDF`` (same parameters, frame and config) whose value and gradient come from
    ``siren_value_and_grad``. field(x) (..., 3) -> (...), the cloud's own units."""

    udf: Any

    @property
    def config(self):
        return self.udf.config

    def normalized(self, xn: jax.Array) -> jax.Array:
        """The field in the normalised frame, as ``UDF.normalized``: the SIREN (explicit pass),
        blended with the UDF's distance grid when it has one (``grid.blend_for_config``)."""
        f = fused_siren_apply(self.udf.config, self.udf.params, xn)
        grid = getattr(self.udf, "grid", None)
        if grid is None:
            return f
        from vger_jax.udf.grid import blend_for_config

        return blend_for_config(f, xn, grid, self.udf.config)

    def __call__(self, x: jax.Array) -> jax.Array:
        x = jnp.asarray(x)
        scale = self.udf.scale.astype(x.dtype)
        return scale * self.normalized((x - self.udf.center.astype(x.dtype)) / scale)


def fused_udf(udf) -> FusedUDF:
    """``udf`` behind the explicit value-and-gradient pass (see the module docstring)."""
    return FusedUDF(udf)


# --- the fit on the explicit pass ----------------------------------------------------------


def fused_udf_loss(params, config, surface: jax.Array, queries: jax.Array, targets: jax.Array, layout: str = "concat"):
    """Same value as ``vger_jax.udf.train.udf_loss``: (L, (L, L_fit, L_surf, L_eik)).

    config: a ``UDFConfig`` (network settings, alpha_surf, alpha_eik). layout "concat": one
    explicit pass over the |B_s| + |B_q| rows (the surface rows' gradients are unused);
    "separate": a forward over the surface rows and a value-and-gradient pass over the queries.
    """
    kw = dict(omega0=config.omega0, output=config.output, precision=config.matmul_precision)
    if layout == "concat":
        n_s = surface.shape[0]
        f_all, g_all = siren_value_and_grad(params, jnp.concatenate([surface, queries]), **kw)
        f_surface, f_q, grad_q = f_all[:n_s], f_all[n_s:], g_all[n_s:]
    elif layout == "separate":
        f_surface = siren_forward(params, surface, **kw)
        f_q, grad_q = siren_value_and_grad(params, queries, **kw)
    else:
        raise ValueError(f"layout must be 'concat' or 'separate', got {layout!r}")
    l_fit = jnp.mean((f_q - targets) ** 2)
    l_surf = jnp.mean(jnp.abs(f_surface))
    l_eik = jnp.mean((safe_norm(grad_q) - 1.0) ** 2)
    loss = l_fit + config.alpha_surf * l_surf + config.alpha_eik * l_eik
    return loss, jnp.stack([loss, l_fit, l_surf, l_eik])


def make_fused_train_chunk(config, layout: str = "concat"):
    """Jitted ``train_chunk(state, batches, targets) -> (state, losses (S, 4))`` with the same
    state, optimiser, batches and targets as ``vger_jax.udf.train.make_train_chunk``."""
    from vger_jax.udf.train import make_optimizer, make_train_step

    loss_fn = functools.partial(fused_udf_loss, config=config, layout=layout)
    step = make_train_step(None, make_optimizer(config), config, loss_fn=loss_fn)

    def train_chunk(state, batches, targets):
        return jax.lax.scan(step, state, (batches.surface, batches.queries, targets))

    return jax.jit(train_chunk, donate_argnums=0)


# --- exact targets inside the step ----------------------------------------------------------


def nearest_distance_fused(queries: jax.Array, points: jax.Array) -> jax.Array:
    """min_p |q − p| (Q,) for queries (Q, 3), points (N, 3): direct differences, exact.

    Written per component (dx² + dy² + dz², no reduction over the size-3 axis) so that the
    whole search is one elementwise producer into one min-reduction: XLA emits it as a single
    reduction kernel and never materialises the (Q, N) matrix. Same arithmetic as
    ``targets.nearest_distance_brute`` without its ``lax.map`` over blocks (a loop of
    Q/512 small kernels per call)."""
    dx, dy, dz = (queries[:, None, axis] - points[None, :, axis] for axis in range(3))
    return jnp.sqrt(jnp.min(dx * dx + dy * dy + dz * dz, axis=1))


def nearest_distance_mm(
    queries: jax.Array, points: jax.Array, candidates: int = 4, precision: str | None = "highest"
) -> jax.Array:
    """min_p |q − p| (Q,): candidates ranked by |p|² − 2 q·p (one matmul), their distances by
    direct differences (the PyTorch reference's ``nearest_distance_fast``, same class)."""
    score = jnp.sum(points * points, -1)[None, :] - 2.0 * jnp.matmul(queries, points.T, precision=precision)
    k = min(candidates, points.shape[0])
    idx = jnp.argmin(score, axis=1)[:, None] if k == 1 else jax.lax.top_k(-score, k)[1]
    diff = queries[:, None, :] - points[idx]  # (Q, k, 3)
    return jnp.sqrt(jnp.min(jnp.sum(diff * diff, -1), axis=1))


IN_STEP_TARGETS = ("direct", "mm")


def make_fast_train_chunk(
    config, *, loss: str = "fused", layout: str = "concat", targets: str = "direct", candidates: int = 4
):
    """Jitted ``train_chunk(state, batches, target_points) -> (state, losses (S, 4))``: the
    fit's chunk with its exact targets computed inside each step of the scan, from the points
    (M, 3) they are distances to, instead of by a separate dispatch per chunk (``fit_udf``:
    ``targets.brute_targets``, a ``lax.map`` of 512-query blocks, ~2000 small kernels per
    200-step chunk at the paper batch).

    loss: ``"fused"`` (``fused_udf_loss`` with ``layout``) or ``"library"``
    (``train.udf_loss``); targets: ``"direct"`` (``nearest_distance_fused``) or ``"mm"``
    (``nearest_distance_mm`` with ``candidates``). Same state, optimiser and batches as
    ``train.make_train_chunk``: a drop-in for it where the caller passes the target points in
    place of the targets."""
    from vger_jax.udf.siren import siren_for
    from vger_jax.udf.train import TrainState, make_optimizer, udf_loss

    if targets not in IN_STEP_TARGETS:
        raise ValueError(f"targets must be one of {IN_STEP_TARGETS}, got {targets!r}")
    optimizer = make_optimizer(config)
    if loss == "fused":
        loss_fn = functools.partial(fused_udf_loss, config=config, layout=layout)
    elif loss == "library":
        loss_fn = functools.partial(udf_loss, module=siren_for(config), config=config)
    else:
        raise ValueError(f"loss must be 'fused' or 'library', got {loss!r}")
    grad_fn = jax.grad(loss_fn, has_aux=True)
    precision = config.matmul_precision if targets == "mm" else None

    def target_fn(queries, points):
        if targets == "direct":
            return nearest_distance_fused(queries, points)
        return nearest_distance_mm(queries, points, candidates, precision=precision)

    def train_chunk(state, batches, target_points):
        def step(state, batch):
            surface, queries = batch
            distance = jax.lax.stop_gradient(target_fn(queries, target_points))
            grads, losses = grad_fn(state.params, surface=surface, queries=queries, targets=distance)
            updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
            params = optax.apply_updates(state.params, updates)
            return TrainState(step=state.step + 1, params=params, opt_state=opt_state), losses

        return jax.lax.scan(step, state, (batches.surface, batches.queries))

    return jax.jit(train_chunk, donate_argnums=0)


def policy_flops_per_state_step(width: int = 256, hidden_layers: int = 3) -> dict:
    """FLOPs of one Euler state-step of the metric policy: the SIREN's value and gradient plus
    the policy's own arithmetic (normalisation, weight, attractor, projection, update), counted
    from ``policy/metric.py`` and ``policy/base.py`` (transcendentals counted as one each)."""
    siren = siren_flops(3, width, hidden_layers, with_gradient=True)
    # u = g/|g|: 3 mul + 2 add + sqrt + 3 div = 9; logit: max, log, add, mul, log-const,
    # mul, sub = ~8; sigmoid ~4; attractor: sub 3, mul 3, norm 6, tanh ratio ~4, scale 3 = 19;
    # projection: dot 5, mul 1, 3 mul, 3 sub = 12; Euler 6; goal test 9.
    policy_elementwise = 9 + 8 + 4 + 19 + 12 + 6 + 9
    total = siren["total_flops_excluding_trig"] + policy_elementwise
    return {
        "siren": siren,
        "policy_elementwise_flops": policy_elementwise,
        "flops_per_state_step_excluding_trig": total,
        "trig_evaluations_per_state_step": siren["trig_evaluations"],
    }


__all__ = [
    "FusedUDF",
    "fused_siren_apply",
    "fused_udf",
    "fused_udf_loss",
    "make_fast_train_chunk",
    "make_fused_train_chunk",
    "nearest_distance_fused",
    "nearest_distance_mm",
    "policy_flops_per_state_step",
    "sincos",
    "siren_flops",
    "siren_forward",
    "siren_layers",
    "siren_value_and_grad",
]
