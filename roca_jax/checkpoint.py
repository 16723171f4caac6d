"""Orbax checkpoints of a run's whole state (networks, optimizers, replay buffer, environments,
keys), so that ``--resume`` continues with exactly the numbers an uninterrupted run gives.

Typed PRNG keys are stored as their raw ``uint32`` data and rewrapped on restore. Nothing is
unpickled: orbax stores arrays with tensorstore and metadata as JSON.
"""

from __future__ import annotations

import os

import jax
import orbax.checkpoint as ocp


def _is_key(x) -> bool:
    return isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _to_raw(tree):
    return jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)


def _abstract_raw(tree):
    """Shapes, dtypes and placements to restore into. The placement is the template's where it
    has one, else this process's first device -- never the one recorded in the checkpoint, so
    that a checkpoint written on a GPU reads on a CPU-only machine and the other way round."""
    default = jax.sharding.SingleDeviceSharding(jax.devices()[0])

    def shape(x):
        raw = jax.eval_shape(jax.random.key_data, x) if _is_key(x) else x
        sharding = getattr(x, "sharding", None) if isinstance(x, jax.Array) else None
        return jax.ShapeDtypeStruct(raw.shape, raw.dtype, sharding=sharding or default)

    return jax.tree.map(shape, tree)


class Checkpointer:
    """Numbered checkpoints of one pytree under ``directory``, the newest ``keep`` kept."""

    def __init__(self, directory: str, keep: int = 2):
        self.directory = os.path.abspath(directory)
        self._manager = ocp.CheckpointManager(
            self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=keep)
        )

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def save(self, step: int, tree) -> None:
        self._manager.save(step, args=ocp.args.StandardSave(_to_raw(tree)))
        self._manager.wait_until_finished()

    def restore(self, like, step: int | None = None):
        """The checkpoint ``step`` (default: the newest) in the structure of ``like``."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        try:
            raw = self._manager.restore(step, args=ocp.args.StandardRestore(_abstract_raw(like)))
        except Exception as err:  # orbax raises several types for missing or damaged files
            raise ValueError(
                f"checkpoint {step} in {self.directory} cannot be read ({type(err).__name__}: "
                f"{err}); it is missing, corrupt or from a different configuration"
            ) from err
        return jax.tree.map(
            lambda r, x: jax.random.wrap_key_data(r, impl=jax.random.key_impl(x))
            if _is_key(x) else r,
            raw, like,
        )


#: A finished run's folder of its members' policies alone (``roca_jax.evaluate`` reads it).
POLICY_DIR = "policy"


def save_policy(run_dir: str, step: int, tree) -> None:
    """Write a finished run's policies (``tree``, stacked over members) to ``run_dir/policy``
    as checkpoint ``step``: megabytes, where a checkpoint with its replay buffer is gigabytes."""
    Checkpointer(os.path.join(run_dir, POLICY_DIR), keep=1).save(step, tree)


def open_existing(directory: str) -> Checkpointer | None:
    """The :class:`Checkpointer` of ``directory`` when it holds a checkpoint, else None. It
    looks before it opens: a Checkpointer creates its folder, and reading should leave a run
    folder as it was."""
    if not os.path.isdir(directory):
        return None
    ckpt = Checkpointer(directory)
    return ckpt if ckpt.latest_step() is not None else None
