"""One tiny SLATE configuration shared by the ``test_slate*.py`` files.

XLA:CPU compiles slowly (tens of seconds for the SLATE train step even at toy sizes), and
every compiled function is cached per configuration. With one configuration everywhere,
parameter init, the train step, the evaluation and ``encode`` compile once per test process.
"""

import functools

import jax

from roca_jax.slate import init_params, make_slate_config
from roca_jax.slate_data import collect

TASK = "navigation3x3"

#: cnn_channels == slot_size lets test_slate_encoder build identity projections.
TINY = dict(
    resolution=16, num_slots=3, slot_size=8, slot_mlp_hidden=16, num_iterations=2,
    cnn_channels=8, cnn_layers=2, dvae_channels=8, dvae_hidden_layers=0, vocab_size=8, d_model=16,
    decoder_blocks=1, decoder_heads=2, dropout=0.0, batch_size=8,
    num_frames=256, val_frames=64, collect_envs=16, steps=8, steps_per_call=4, log_every=4,
    eval_every=4, checkpoint_every=4, eval_batch=32,
    lr_dvae=1e-3, lr_encoder=1e-3, lr_decoder=1e-3, lr_warmup_steps=0, tau_steps=100,
)


def cli_args() -> list[str]:
    """``--task ... --preset quick --set field=value ...`` giving exactly :func:`config`."""
    args = ["--task", TASK, "--preset", "quick"]
    for field, value in TINY.items():
        args += ["--set", f"{field}={value}"]
    return args


@functools.cache
def config():
    return make_slate_config(TASK, "quick", **TINY)


@functools.cache
def params():
    # The same jitted call as Pretrainer.init, so the compilation is shared with it.
    c = config()
    return jax.jit(init_params, static_argnums=0)(c, jax.random.key(c.seed))


@functools.cache
def rollout(count: int = 256, seed: int = 3):
    """Random-policy frames, masks and episode starts of 16 environments (time-major)."""
    return collect(TASK, count, seed, "train", num_envs=16, verbose=False)
