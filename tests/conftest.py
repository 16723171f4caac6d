import jax.numpy as jnp
import numpy as np
import pytest

from envs.shapes2d import COLORS, Shapes2DState


def hand_state(env, positions, active=None, step=0):
    """A Shapes2D state with the given (row, col) per object and default shapes/colours."""
    n = env.num_objects
    positions = np.asarray(positions, np.int32)
    assert positions.shape == (n, 2)
    active = np.ones(n, bool) if active is None else np.asarray(active, bool)
    return Shapes2DState(
        positions=jnp.asarray(positions),
        active=jnp.asarray(active),
        shapes=jnp.asarray(np.arange(n) % 8, jnp.int32),
        colors=jnp.asarray(COLORS[np.arange(n) % 8]),
        step=jnp.int32(step),
        episode_return=jnp.float32(0.0),
    )


@pytest.fixture
def make_state():
    return hand_state
