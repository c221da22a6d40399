"""APPLE (Active Perception Policy Learning) on Stable-Baselines3.

The algorithms (AppleSAC, AppleCrossQ and the paper's baselines) are being built; the environments they train on are
in :mod:`apple_envs`.
"""

__version__ = "0.1.0"
