"""The image-glimpse tasks: CircleSquare (and HideAndSeek) and CIFAR10."""

from apple_envs.glimpse.circle_square import CircleSquareVectorEnv
from apple_envs.glimpse.datasets import CIFAR10Images, CircleSquareImages, ImageClassificationDataset, read_cifar10_binary
from apple_envs.glimpse.glimpse_env import CIFAR10VectorEnv, GlimpseClassificationVectorEnv

__all__ = [
    "CIFAR10Images",
    "CIFAR10VectorEnv",
    "CircleSquareImages",
    "CircleSquareVectorEnv",
    "GlimpseClassificationVectorEnv",
    "ImageClassificationDataset",
    "read_cifar10_binary",
]
