"""The fixed grid-search motion of APPLE-GRID: a serpentine over the workspace, derived from step size and step limit."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


def position_key(observation_space: gym.spaces.Dict) -> str:
    """The one observation key that holds the sensor position: a Box of shape (2,) or (3,) named ``*pos*``."""
    candidates = [
        key
        for key, space in observation_space.spaces.items()
        if isinstance(space, gym.spaces.Box) and space.shape in ((2,), (3,)) and "pos" in key.lower()
    ]
    if len(candidates) != 1:
        raise ValueError(
            f"APPLE-GRID needs exactly one position observation (a (2,) or (3,) Box named '*pos*'), found {candidates}."
        )
    return candidates[0]


def grid_waypoints(start: np.ndarray, step_length: float, step_limit: int) -> np.ndarray:
    """The serpentine path for one episode, as polyline vertices ``(m, 2)`` in normalized coordinates [-1, 1]^2.

    The path goes to the corner closest to ``start``, then sweeps vertically first, column by column towards the
    opposite side, with as many equally spaced columns as the episode's path length (``step_limit * step_length``)
    allows after reaching the corner.
    """
    corner = np.where(start >= 0, 1.0, -1.0)
    budget = step_limit * step_length - np.linalg.norm(start - corner)
    # k columns of vertical length 2, joined by horizontal moves that add up to 2: length 2k + 2 (k >= 2)
    columns = max(1, int((budget - 2.0) // 2.0)) if budget >= 6.0 else 1
    xs = np.linspace(corner[0], -corner[0], columns) if columns > 1 else np.array([corner[0]])
    vertices = [start, corner]
    y_from = corner[1]
    for column, x in enumerate(xs):
        if column > 0:
            vertices.append(np.array([x, y_from]))
        vertices.append(np.array([x, -y_from]))
        y_from = -y_from
    return np.array(vertices, dtype=np.float64)


def point_along(vertices: np.ndarray, distance: float) -> np.ndarray:
    """The point at arc length ``distance`` along a polyline (its end beyond its length)."""
    segments = np.diff(vertices, axis=0)
    lengths = np.linalg.norm(segments, axis=-1)
    for origin, segment, length in zip(vertices[:-1], segments, lengths, strict=False):
        if distance <= length and length > 0:
            return origin + segment * (distance / length)
        distance -= length
    return vertices[-1]


def grid_actions(start: np.ndarray, current: np.ndarray, steps: np.ndarray, step_length: float, step_limit: int) -> np.ndarray:
    """Actions that move each sensor from ``current`` to its path point of the next step.

    :param start: ``(n, 2)`` positions at the start of each episode.
    :param current: ``(n, 2)`` current positions.
    :param steps: ``(n,)`` steps taken so far in each episode.
    :param step_length: Displacement (normalized) of a unit action in one step.
    :param step_limit: Episode length.
    :return: ``(n, 2)`` actions in the unit disk.
    """
    actions = np.zeros_like(current, dtype=np.float32)
    for i in range(len(start)):
        target = point_along(grid_waypoints(start[i], step_length, step_limit), (steps[i] + 1) * step_length)
        move = (target - current[i]) / step_length
        actions[i] = move / max(1.0, float(np.linalg.norm(move)))
    return actions
