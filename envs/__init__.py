"""Pure-JAX environments for ROCA: Shapes2D grid worlds and Object Reaching.

``env, params = envs.make("Navigation5x5")`` gives a functional environment;
``import envs`` also registers every task with gymnasium as ``roca/<Name>-v0``.
This package never imports ``roca_jax``.
"""

from envs.environment import Environment
from envs.registry import make, register_gymnasium, registered_names, resolve_name
from envs.shapes2d import Shapes2D, Shapes2DParams, Shapes2DState

register_gymnasium()

__all__ = [
    "Environment",
    "Shapes2D",
    "Shapes2DParams",
    "Shapes2DState",
    "make",
    "register_gymnasium",
    "registered_names",
    "resolve_name",
]
