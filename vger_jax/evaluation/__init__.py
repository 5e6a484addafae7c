"""Evaluation harnesses that run every stage together (above the stages, beside the commands).

``scene_suite``: the paper's Sec. 4 protocol on the synthetic scene suite (SYNTHETIC: renders
of known scenes stand in for the video and 3D models). The experiments in ``experiments/``
build their tables on it.
"""

__all__ = ["scene_suite"]
