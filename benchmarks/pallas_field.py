"""The SIREN's value and input gradient as one Pallas kernel: an experiment-grade probe.

Issue 16 asks whether the policy's field evaluation — f(x) and ∇f(x) of the SIREN, four square
(B, 256) x (256, 256) float32 GEMMs plus a sine and cosine per hidden unit — gets faster when
the sines and cosines are computed inside the GEMM kernel instead of by XLA fusions between
cuBLAS calls (whose elementwise traffic through HBM is what the library path loses against
the GEMMs alone). This module is that kernel. It computes exactly the maths of
``vger_jax.udf.siren_grad.siren_value_and_grad`` (see there):

    z_l = ω (h_{l-1} W_l + b_l),  h_l = sin z_l ;  o = h_L w + b,  f = |o| ("abs") or o
    g_L = ω cos z_L ⊙ w ;  g_{l-1} = ω cos z_{l-1} ⊙ (g_l W_l^T) ;  ∇f = sign(o) g_1 W_1^T

How the kernel is laid out (``jax.experimental.pallas``; on a GPU the Triton lowering, on the
CPU ``interpret=True``):

* The grid runs over blocks of ``block_rows`` points; one program does the whole pass for its
  block. Its activations live in a scratch output in global memory (L2-resident per block:
  two slots of (block_rows, width), one layer's input and its output, reused for g in the
  backward) and every layer's cosines in another; a CTA barrier (``__syncthreads``) separates
  a layer's stores from the next layer's loads.
* A 256 x 256 float32 weight (256 KB) does not fit one program's shared memory, so each
  hidden GEMM is tiled over N and K inside the kernel, in ``chunk``-wide column chunks: a
  loop over the output chunks j, each the sum over k of one (block_rows, chunk) x (chunk,
  chunk) dot of an activation chunk and a weight tile W_l[k-chunk, j-chunk] read from the
  weight ref with ``pl.ds`` (the weights stay in L2 across programs). ``inner="loop"``: the
  sum over k is a loop too, its activation chunks read from the scratch (small code, Triton
  pipelines the loads); ``"unrolled"``: the k terms unrolled, the layer's activations read
  into registers once (a large kernel: slow to compile). The bias, ω, sine and cosine are
  applied to each output chunk as soon as its sum is complete. The backward product g W^T
  reads tiles of W^T, transposed once outside the kernel. (A first version, fully unrolled,
  activations and cosines in registers and the backward reading W's tiles transposed, asked
  Triton for 540-600 KB of shared memory, over the H100's 227 KB.) The 3 -> width input layer and the width -> 1 read-out are elementwise broadcasts
  and row sums (K = 3 and N = 1 are too small for a dot).
* The dots are float32 at full precision (``lax.Precision.HIGHEST``: Triton's IEEE input
  precision, no TF32) unless ``precision`` names another (e.g. a ``lax.DotAlgorithmPreset``
  such as ``TF32_TF32_F32_X3``; rows that use one say so: they are not float32 highest).
* The sine and cosine share one Cody–Waite reduction by π and the polynomials of
  ``numerics``/``siren_grad`` (``trig="poly"``; the reduction uses floor(x/π + ½) where the
  library rounds half to even: same values), or Triton's libdevice ``sin``/``cos``
  (``trig="libdevice"``).

``matmul_pallas`` is a plain tiled Pallas GEMM (no sine), for seeing what Triton's float32 dot
does at these shapes against cuBLAS. ``experiments/gpu_all.py --part pallas_field`` times both
against the library (results: BENCHMARKS.md, "Pallas"). It lives beside the PyTorch
reference, not in the package: it is a measurement, slower than the library's path on the
GPUs it ran on. Correctness against the library: tests/test_pallas_field.py (CPU, interpret
mode).
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

from vger_jax.numerics import _INV_PI, _parity_sign, _reduce, _sin_reduced
from vger_jax.udf.siren_grad import _cos_reduced, siren_layers

TRIG = ("poly", "libdevice")
INNER = ("unrolled", "loop")


def _default_interpret() -> bool:
    return jax.default_backend() == "cpu"


def _compiler_params(num_warps: int | None, num_stages: int | None):
    """Triton compiler parameters (``jax.experimental.pallas.triton.CompilerParams``, jax
    0.10-0.11). Always passed on a GPU: with none, ``pallas_call`` picks the Mosaic GPU
    backend when ``jax_pallas_use_mosaic_gpu`` is on (the default in jax 0.10), which has no
    lowering for these dots."""
    from jax.experimental.pallas import triton as plt

    return plt.CompilerParams(num_warps=num_warps, num_stages=num_stages)


def _barrier() -> None:
    """A CTA barrier (``__syncthreads``) between the scratch stores and loads (GPU only)."""
    from jax.experimental.pallas import triton as plt

    plt.debug_barrier()


def _is_power_of_two(n: int) -> bool:
    return n > 0 and n & (n - 1) == 0


def _sincos(z: jax.Array, trig: str) -> tuple[jax.Array, jax.Array]:
    if trig == "libdevice":
        return jnp.sin(z), jnp.cos(z)
    k = jnp.floor(z * _INV_PI + 0.5)  # Triton has no round: floor(x + ½) reduces as well
    r = _reduce(z, k)
    s = _parity_sign(k)
    return s * _sin_reduced(r), s * _cos_reduced(r)


def _dot(a, b, precision, transpose_b: bool = False):
    """a @ b (or a @ b.T) in float32, as one Triton dot (``lax.dot_general``: the Triton
    lowering reads ``precision``; ``pl.dot`` is deprecated in jax 0.10 and absent later)."""
    dims = (((1,), (1 if transpose_b else 0,)), ((), ()))
    return jax.lax.dot_general(a, b, dims, precision=precision, preferred_element_type=jnp.float32)


def _field_kernel(
    x_ref,
    w_in_ref,
    b_in_ref,
    *refs,
    n_hidden: int,
    width: int,
    chunk: int,
    in_dim: int,
    omega0: float,
    output: str,
    precision,
    trig: str,
    inner: str,
    block_rows: int,
    barrier: bool,
):
    """One block of points: the forward sweep, the read-out and the backward sweep."""
    n_sq = n_hidden - 1
    w_refs = refs[:n_sq]
    wt_refs = refs[n_sq : 2 * n_sq]
    b_refs = refs[2 * n_sq : 3 * n_sq]
    w_out_ref, b_out_ref, f_ref, g_ref, act_ref, cos_ref = refs[3 * n_sq : 3 * n_sq + 6]
    chunks = width // chunk
    cols = [pl.ds(j * chunk, chunk) for j in range(chunks)]

    def sync():
        if barrier:
            _barrier()

    def col(j):  # the j-th column chunk, j traced (a loop index)
        return pl.ds(pl.multiple_of(j * chunk, chunk), chunk)

    def loop(body):
        jax.lax.fori_loop(0, chunks, lambda j, carry: (body(j), carry)[1], 0)

    def chunk_product(src, regs, mat_ref, cj):
        """(bm, chunk): the block's rows times the column chunk cj of mat_ref (W or W^T), summed
        over the K chunks; the rows are scratch slot ``src`` (inner "loop": K in a loop) or
        ``regs``, their K chunks already in registers (inner "unrolled")."""
        if regs is None:
            return jax.lax.fori_loop(
                0,
                chunks,
                lambda k, acc: acc + _dot(act_ref[src, :, col(k)], mat_ref[col(k), cj], precision),
                jnp.zeros((block_rows, chunk), jnp.float32),
            )
        acc = _dot(regs[0], mat_ref[cols[0], cj], precision)
        for k in range(1, chunks):
            acc = acc + _dot(regs[k], mat_ref[cols[k], cj], precision)
        return acc

    # input layer: K = in_dim (3), elementwise
    xs = [x_ref[:, i][:, None] for i in range(in_dim)]  # (bm, 1) each

    def input_chunk(j):
        cj = col(j)
        z = b_in_ref[cj][None, :]
        for i in range(in_dim):
            z = z + xs[i] * w_in_ref[i, cj][None, :]
        s, c = _sincos(omega0 * z, trig)
        act_ref[0, :, cj] = s
        cos_ref[0, :, cj] = c

    loop(input_chunk)
    sync()
    # square hidden layers: output chunks in a loop, K tiled (static) over the chunks of the
    # block's activations, which are read back from the scratch into registers once a layer
    for layer in range(1, n_hidden):
        src, dst = (layer - 1) % 2, layer % 2
        h = [act_ref[src, :, cols[k]] for k in range(chunks)] if inner == "unrolled" else None
        w_ref, b_ref = w_refs[layer - 1], b_refs[layer - 1]

        def hidden_chunk(j, h=h, w_ref=w_ref, b_ref=b_ref, src=src, dst=dst, layer=layer):
            cj = col(j)
            acc = chunk_product(src, h, w_ref, cj)
            s, c = _sincos(omega0 * (acc + b_ref[cj][None, :]), trig)
            act_ref[dst, :, cj] = s
            cos_ref[layer, :, cj] = c

        loop(hidden_chunk)
        sync()
    # read-out: N = 1, a row sum
    last = (n_hidden - 1) % 2
    w_out = [w_out_ref[cols[j]][None, :] for j in range(chunks)]
    o = b_out_ref[0] + jnp.sum(act_ref[last, :, cols[0]] * w_out[0], axis=1)
    for j in range(1, chunks):
        o = o + jnp.sum(act_ref[last, :, cols[j]] * w_out[j], axis=1)
    sync()  # the activations' scratch is reused for the backward's g
    # backward sweep: g_{l-1}[:, k] = ω cos z_{l-1}[:, k] ⊙ Σ_j g_l[:, j] W_l^T[j, k]
    g = [omega0 * cos_ref[n_hidden - 1, :, cols[j]] * w_out[j] for j in range(chunks)]
    if inner == "loop":  # g_L through the scratch too, in the slot the first layer reads
        for j in range(chunks):
            act_ref[n_hidden % 2, :, cols[j]] = g[j]
        sync()
    for layer in range(n_hidden - 1, 0, -1):
        src, dst = (layer + 1) % 2, layer % 2
        wt_ref = wt_refs[layer - 1]
        g_in = g if inner == "unrolled" else None

        def backward_chunk(k, g=g_in, wt_ref=wt_ref, src=src, dst=dst, layer=layer):
            ck = col(k)
            act_ref[dst, :, ck] = omega0 * cos_ref[layer - 1, :, ck] * chunk_product(src, g, wt_ref, ck)

        loop(backward_chunk)
        sync()
        g = [act_ref[dst, :, cols[k]] for k in range(chunks)]
    sign = jnp.sign(o) if output == "abs" else None
    f_ref[...] = jnp.abs(o) if output == "abs" else o
    for i in range(in_dim):  # ∇f_i = Σ_j g_j · W_in[i, j-chunk]
        gi = jnp.sum(g[0] * w_in_ref[i, cols[0]][None, :], axis=1)
        for j in range(1, chunks):
            gi = gi + jnp.sum(g[j] * w_in_ref[i, cols[j]][None, :], axis=1)
        g_ref[:, i] = gi if sign is None else sign * gi


def siren_value_and_grad_pallas(
    params: Any,
    x: jax.Array,
    *,
    omega0: float = 25.0,
    output: str = "abs",
    block_rows: int = 32,
    chunk: int = 64,
    precision=jax.lax.Precision.HIGHEST,
    trig: str = "poly",
    inner: str = "loop",
    num_warps: int | None = None,
    num_stages: int | None = None,
    interpret: bool | None = None,
) -> tuple[jax.Array, jax.Array]:
    """(f (N,), ∇ₓf (N, 3)) of the SIREN ``params`` (flax layout: sine_0.., readout) at x (N, 3)
    float32: ``siren_value_and_grad`` as one Pallas kernel (module docstring).

    block_rows: points per program (a power of two; >= 16 for Triton's dot on a GPU). chunk:
    the units per column chunk of the activations and the side of the weight tiles (a power of
    two dividing the width; clipped to the width; >= 16 on a GPU). N need not be a multiple of
    block_rows (the tail block is padded). inner: "loop" or "unrolled" (the sum over the K
    chunks; module docstring). trig: "poly" or "libdevice". interpret: None runs the
    interpreter when the default backend is the CPU. num_warps / num_stages: Triton's (None: Pallas's defaults).
    """
    if output not in ("abs", "linear"):
        raise ValueError(f"output must be 'abs' or 'linear', got {output!r}")
    if trig not in TRIG:
        raise ValueError(f"trig must be one of {TRIG}, got {trig!r}")
    if inner not in INNER:
        raise ValueError(f"inner must be one of {INNER}, got {inner!r}")
    hidden, (w_out, b_out) = siren_layers(params)
    w_in, b_in = hidden[0]
    in_dim, width = w_in.shape
    x = jnp.asarray(x)
    if x.ndim != 2 or x.shape[1] != in_dim:
        raise ValueError(f"x must have shape (N, {in_dim}) (points in rows), got {tuple(x.shape)}")
    if x.dtype != jnp.float32:
        raise TypeError(f"x must be float32 (this kernel is float32 throughout), got {x.dtype}")
    for W, _ in hidden[1:]:
        if W.shape != (width, width):
            raise ValueError(f"hidden layers must be {width} x {width}, got {W.shape}")
    if w_out.shape != (width, 1):
        raise ValueError(f"read-out kernel must be ({width}, 1), got {w_out.shape}")
    chunk = min(chunk, width)
    if not (_is_power_of_two(block_rows) and _is_power_of_two(chunk) and width % chunk == 0):
        raise ValueError(
            f"block_rows ({block_rows}) and chunk ({chunk}) must be powers of two, chunk dividing the width {width}"
        )
    if interpret is None:
        interpret = _default_interpret()
    n = x.shape[0]
    n_pad = -(-n // block_rows) * block_rows
    if n_pad != n:
        x = jnp.pad(x, ((0, n_pad - n), (0, 0)))
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    squares = [f32(W) for W, _ in hidden[1:]]
    biases = [f32(b) for _, b in hidden[1:]]
    n_hidden = len(hidden)
    transposed = [W.T for W in squares]  # the backward's tiles, read untransposed
    operands = [x, f32(w_in), f32(b_in), *squares, *transposed, *biases, f32(w_out[:, 0]), f32(b_out)]

    def full(a):
        return pl.BlockSpec(a.shape, lambda i, nd=a.ndim: (0,) * nd)

    in_specs = [pl.BlockSpec((block_rows, in_dim), lambda i: (i, 0))] + [full(a) for a in operands[1:]]
    out_shape = [
        jax.ShapeDtypeStruct((n_pad,), jnp.float32),
        jax.ShapeDtypeStruct((n_pad, in_dim), jnp.float32),
    ]
    out_specs = [
        pl.BlockSpec((block_rows,), lambda i: (i,)),
        pl.BlockSpec((block_rows, in_dim), lambda i: (i, 0)),
    ]
    # scratch in global memory (L2), one slice of rows per program: the activations (two
    # slots, one layer's input and its output; g in the backward) and every layer's cosines
    out_shape += [
        jax.ShapeDtypeStruct((2, n_pad, width), jnp.float32),
        jax.ShapeDtypeStruct((n_hidden, n_pad, width), jnp.float32),
    ]
    out_specs += [
        pl.BlockSpec((2, block_rows, width), lambda i: (0, i, 0)),
        pl.BlockSpec((n_hidden, block_rows, width), lambda i: (0, i, 0)),
    ]
    kernel = functools.partial(
        _field_kernel,
        n_hidden=n_hidden,
        width=width,
        chunk=chunk,
        in_dim=in_dim,
        omega0=float(omega0),
        output=output,
        precision=precision,
        trig=trig,
        inner=inner,
        block_rows=block_rows,
        barrier=not interpret,
    )
    outs = pl.pallas_call(
        kernel,
        out_shape=out_shape,
        grid=(n_pad // block_rows,),
        in_specs=in_specs,
        out_specs=out_specs,
        interpret=interpret,
        compiler_params=None if interpret else _compiler_params(num_warps, num_stages),
        name="siren_value_and_grad",
    )(*operands)
    f, grad = outs[0], outs[1]
    if n_pad != n:
        f, grad = f[:n], grad[:n]
    return f, grad


def _matmul_kernel(x_ref, w_ref, o_ref, *, k_chunks: int, block_k: int, precision):
    def step(k, acc):
        ck = pl.ds(pl.multiple_of(k * block_k, block_k), block_k)
        return acc + _dot(x_ref[:, ck], w_ref[ck, :], precision)

    acc = jnp.zeros(o_ref.shape, jnp.float32)
    o_ref[...] = jax.lax.fori_loop(0, k_chunks, step, acc)


def matmul_pallas(
    x: jax.Array,
    w: jax.Array,
    *,
    block_m: int = 64,
    block_n: int = 64,
    block_k: int = 32,
    precision=jax.lax.Precision.HIGHEST,
    num_warps: int | None = None,
    num_stages: int | None = None,
    interpret: bool | None = None,
) -> jax.Array:
    """x (M, K) @ w (K, N) float32 as a plain tiled Pallas kernel: a (M/block_m, N/block_n)
    grid, a loop over K in ``block_k`` steps (Triton pipelines its loads over ``num_stages``).
    Block sizes must divide the shapes."""
    (m, k), (k2, n) = x.shape, w.shape
    if k != k2:
        raise ValueError(f"inner dimensions differ: {x.shape} @ {w.shape}")
    if m % block_m or n % block_n or k % block_k:
        raise ValueError(f"blocks ({block_m}, {block_n}, {block_k}) must divide ({m}, {n}, {k})")
    if interpret is None:
        interpret = _default_interpret()
    kernel = functools.partial(_matmul_kernel, k_chunks=k // block_k, block_k=block_k, precision=precision)
    return pl.pallas_call(
        kernel,
        out_shape=jax.ShapeDtypeStruct((m, n), jnp.float32),
        grid=(m // block_m, n // block_n),
        in_specs=[
            pl.BlockSpec((block_m, k), lambda i, j: (i, 0)),
            pl.BlockSpec((k, block_n), lambda i, j: (0, j)),
        ],
        out_specs=pl.BlockSpec((block_m, block_n), lambda i, j: (i, j)),
        interpret=interpret,
        compiler_params=None if interpret else _compiler_params(num_warps, num_stages),
        name="matmul_f32",
    )(x, w)


__all__ = ["INNER", "TRIG", "matmul_pallas", "siren_value_and_grad_pallas"]
