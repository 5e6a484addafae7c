"""SIREN (Sitzmann et al. 2020) in flax, with the reference initialisation.

h_l = sin(ω0 (W_l h_{l-1} + b_l)) for l = 1..L, then a linear read-out to one value.

Flax's ``Dense`` initialises biases to zero. With zero biases every layer is an odd
function, so the whole initial network satisfies f(−x) = −f(x) — a bad prior for a distance
field, which is even about nothing in particular and non-negative everywhere. The reference
initialisation draws biases too (PAPER_NOTES §5):

* first layer  W ~ U(±1/n_in)
* later layers W ~ U(±√(6/n_in)/ω0)
* every bias   b ~ U(±1/√n_in)
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import linen as nn

from vger_jax.numerics import fast_sin


def _uniform(bound: float):
    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


class Siren(nn.Module):
    """Maps points (..., in_dim) to scalars (...). Used in the normalised [-1, 1] frame."""

    hidden_layers: int = 3  # number of sine layers (paper: 3)
    width: int = 256  # units per sine layer (paper: 256)
    omega0: float = 25.0  # frequency scale ω0 (paper: 25)
    output: str = "abs"  # "abs": f = |readout| (non-negative, as a UDF is); "linear": raw readout
    # GPUs run float32 matmuls as TF32 by default: a 1e-3 relative error in ω0·(Wx + b), with
    # ω0 = 25 and arguments of tens of radians, is a phase error of hundredths of a radian.
    precision: str = "highest"  # jax.lax.Precision name for the Dense layers

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        h = x
        for layer in range(self.hidden_layers):
            n_in = h.shape[-1]
            w_bound = 1.0 / n_in if layer == 0 else math.sqrt(6.0 / n_in) / self.omega0
            dense = nn.Dense(
                self.width,
                kernel_init=_uniform(w_bound),
                bias_init=_uniform(1.0 / math.sqrt(n_in)),
                precision=self.precision,
                name=f"sine_{layer}",
            )
            h = fast_sin(self.omega0 * dense(h))  # jnp.sin is ~8x slower on XLA:CPU
        out = nn.Dense(
            1,
            kernel_init=_uniform(math.sqrt(6.0 / self.width) / self.omega0),
            bias_init=_uniform(1.0 / math.sqrt(self.width)),
            precision=self.precision,
            name="readout",
        )(h)[..., 0]
        # A linear read-out lets the fit settle into a *signed* field on closed surfaces: it
        # meets L_surf and L_eik exactly and is smoother than the UDF's kink, and L_fit alone
        # is too weak to leave it (measured: L_fit flat, |f - d| ≈ d). |·| makes that signed
        # field the UDF itself, as in CAP-UDF and NeuralUDF.
        return jnp.abs(out) if self.output == "abs" else out


def init_siren(key: jax.Array, hidden_layers: int = 3, width: int = 256, omega0: float = 25.0, output: str = "abs"):
    """Returns (module, params) for a SIREN on 3-D inputs."""
    if output not in ("abs", "linear"):
        raise ValueError(f"SIREN output must be 'abs' or 'linear' (got {output!r})")
    module = Siren(hidden_layers=hidden_layers, width=width, omega0=omega0, output=output)
    params = module.init(key, jnp.zeros((1, 3), jnp.float32))["params"]
    return module, params


def siren_for(config) -> Siren:
    """The SIREN a ``UDFConfig`` describes."""
    return Siren(
        hidden_layers=config.hidden_layers,
        width=config.width,
        omega0=config.omega0,
        output=config.output,
        precision=config.matmul_precision,
    )
