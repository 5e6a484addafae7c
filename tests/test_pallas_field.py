"""The Pallas SIREN value-and-gradient kernel (benchmarks/pallas_field.py) against the
library's explicit pass (``siren_grad.siren_value_and_grad``), on the CPU in interpret mode.

Tiny networks (width 32, chunks of 16: the kernel's K and N tiling runs with 2 x 2 weight tiles
per square layer) so that the interpreter takes seconds. Tolerance: F32_RTOL 5e-6 of the
largest entry, for f and for ∇f (float32 against float32: the same maths, summed in another
order; measured ~1e-6 for ∇f, ~2e-7 for f).
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.udf.siren import init_siren
from vger_jax.udf.siren_grad import siren_value_and_grad

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.pallas_field import matmul_pallas, siren_value_and_grad_pallas  # noqa: E402

F32_RTOL = 5e-6
WIDTH, CHUNK = 32, 16


def _field(output: str, hidden_layers: int = 3, seed: int = 0):
    _, params = init_siren(jax.random.key(seed), hidden_layers=hidden_layers, width=WIDTH, output=output)
    return dict(params)  # a plain dict (flax's type hints say FrozenDict)


def _points(n: int, seed: int = 1) -> jax.Array:
    return jax.random.uniform(jax.random.key(seed), (n, 3), jnp.float32, -1.0, 1.0)


def _max_rel(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize(
    "output,hidden_layers,n,block_rows,chunk,inner",
    [
        ("abs", 3, 64, 16, CHUNK, "unrolled"),
        ("linear", 3, 64, 32, CHUNK, "unrolled"),
        ("abs", 3, 64, 16, CHUNK, "loop"),
        ("linear", 2, 64, 32, CHUNK, "loop"),
        ("abs", 2, 50, 16, CHUNK, "unrolled"),  # N not a multiple of block_rows: padded tail block
        ("linear", 2, 64, 16, WIDTH, "unrolled"),  # one chunk: no tiling
    ],
)
def test_value_and_gradient_match_the_library(output, hidden_layers, n, block_rows, chunk, inner):
    params = _field(output, hidden_layers)
    x = _points(n)
    f_ref, g_ref = siren_value_and_grad(params, x, omega0=25.0, output=output)
    f, g = siren_value_and_grad_pallas(
        params, x, omega0=25.0, output=output, block_rows=block_rows, chunk=chunk, inner=inner, interpret=True
    )
    assert f.shape == (n,) and g.shape == (n, 3)
    assert f.dtype == jnp.float32 and g.dtype == jnp.float32
    assert _max_rel(f, f_ref) < F32_RTOL
    assert _max_rel(g, g_ref) < F32_RTOL
    if output == "abs":
        assert float(jnp.min(f)) >= 0.0


def test_the_tolerance_sees_a_wrong_field():
    """The comparison can fail: the kernel at another ω0, or with one weight changed, is far
    outside F32_RTOL of the library."""
    params = _field("abs")
    x = _points(64)
    f_ref, g_ref = siren_value_and_grad(params, x, omega0=25.0, output="abs")
    f, g = siren_value_and_grad_pallas(params, x, omega0=25.5, block_rows=16, chunk=CHUNK, interpret=True)
    assert _max_rel(g, g_ref) > 100 * F32_RTOL
    kernel = jnp.asarray(params["sine_1"]["kernel"])
    bumped = dict(params, sine_1=dict(params["sine_1"], kernel=kernel.at[WIDTH - 1, 0].add(1e-3)))
    f, g = siren_value_and_grad_pallas(bumped, x, omega0=25.0, block_rows=16, chunk=CHUNK, interpret=True)
    assert max(_max_rel(f, f_ref), _max_rel(g, g_ref)) > 10 * F32_RTOL


def test_bad_inputs_raise_clear_errors():
    params = _field("abs", hidden_layers=2)
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        siren_value_and_grad_pallas(params, jnp.zeros((8, 4), jnp.float32), interpret=True)
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        siren_value_and_grad_pallas(params, jnp.zeros((3,), jnp.float32), interpret=True)
    with pytest.raises(TypeError, match="float32"):
        siren_value_and_grad_pallas(params, jnp.zeros((8, 3), jnp.float16), interpret=True)
    with pytest.raises(ValueError, match="powers of two"):
        siren_value_and_grad_pallas(params, _points(8), block_rows=24, interpret=True)
    with pytest.raises(ValueError, match="output"):
        siren_value_and_grad_pallas(params, _points(8), output="signed", interpret=True)
    with pytest.raises(ValueError, match="not SIREN parameters"):
        siren_value_and_grad_pallas({"dense": {}}, _points(8), interpret=True)


def test_plain_pallas_matmul_matches_xla():
    a = jax.random.normal(jax.random.key(2), (64, 64), jnp.float32)
    b = jax.random.normal(jax.random.key(3), (64, 32), jnp.float32)
    out = matmul_pallas(a, b, block_m=32, block_n=16, block_k=16, interpret=True)
    assert _max_rel(out, jnp.dot(a, b, precision="highest")) < F32_RTOL
    with pytest.raises(ValueError, match="must divide"):
        matmul_pallas(a, b, block_m=48, interpret=True)
