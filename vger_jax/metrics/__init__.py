"""Evaluation metrics: trajectories (Fréchet, clearance, success) and reconstructions (Chamfer, ICP)."""
