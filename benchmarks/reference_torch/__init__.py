"""PyTorch reference implementations of the paper's UDF recipe (``udf``) and the metric
policy's batched rollout (``policy``), for timing vger_jax against on the same card
(experiments/gpu_all.py). Not part of the vger_jax package; needs torch."""
