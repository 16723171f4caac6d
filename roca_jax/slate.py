"""SLATE, the frozen object-centric encoder of ROCA, in Flax (``shared/REFERENCE.md`` section 3).

The variant is the one of the OCRL project that the paper uses: slot attention reads a pixel
CNN (not the dVAE token embeddings), and a transformer decoder predicts the dVAE tokens of the
image autoregressively from the slots.

::

    image [B, R, R, 3] in [0, 1] ──dVAE encoder──> token log-probs [B, R/4, R/4, V]
          │                                          │ Gumbel-softmax (soft)  │ hard tokens
          │                                          v                        v (detached)
          │                                dVAE decoder -> recon      transformer decoder
          └──CNN + position ramps──> slot attention ──slots [B, K, D]──linear──┘ (cross-attn)

Every size is a field of :class:`SlateConfig`; :func:`make_slate_config` builds the per-task
presets (``paper``: the table of the reference; ``quick``: small enough for a 2-core CPU).

Choices the reference leaves open, taken from the authors' code and switchable here:

* ``conv_group_norm=False`` (default): every conv "block" is conv (with bias) -> ReLU, as the
  OCRL ``Conv2dBlock``; ``True`` puts a GroupNorm with one group between a bias-free conv and
  the ReLU, as the original SLATE code. The last conv of each stack is a plain conv with bias
  and no activation.
* ``decoder_variant="ocrl"``, ``encoder_variant="ocrl"`` (defaults): the transformer decoder
  and the slot encoder as the OCRL code, down to their initialisation (see
  :class:`SlateConfig`); ``"v1"`` is this project's first version, kept so that parameters
  trained with it still load and run as trained.
* The dVAE decoder is 1x1 block, then twice [3x3, 1x1, 1x1 blocks, 1x1 block to 4 x 64
  channels, 2x pixel shuffle], then a 1x1 conv to 3 channels (the authors' layer list).
* ``target_tokens="sample"``: the transformer's targets are hard Gumbel samples of the dVAE
  (the authors' ``gumbel_softmax(hard=True)``, with noise independent of the soft sample);
  ``"argmax"`` takes the most probable token instead.
* Multi-head slot attention normalises over heads and slots jointly, as the authors' code;
  the exposed attention is summed over heads, so it is a distribution over slots per input.
* ``clip_norm_type="inf"``: "gradient clipping 0.05" is the authors' ``clip_grad_norm_`` with
  their default infinity norm, over all parameters at once; ``"l2"`` clips the global L2 norm.

Images enter the model as float32 in [0, 1] at ``resolution``; :func:`preprocess` turns the
environment's uint8 frames into that (bicubic resize inside jit).
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, Literal

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

import envs
from roca_jax.fields import check_types, static

# Initialisers matching the authors' torch code: xavier-uniform linears and plain convs,
# kaiming-uniform convs inside blocks (followed by a norm, so without bias).
_xavier = nn.initializers.xavier_uniform()
_kaiming = nn.initializers.variance_scaling(2.0, "fan_in", "uniform")
LN_EPS = 1e-5  # torch's LayerNorm / GroupNorm default


def _xavier_gain(gain: float):
    """torch's ``xavier_uniform_(w, gain)``: bound ``gain * sqrt(6 / (fan_in + fan_out))``."""
    return nn.initializers.variance_scaling(gain * gain, "fan_avg", "uniform")


def _uniform(bound: float):
    return lambda key, shape, dtype=jnp.float32: jax.random.uniform(key, shape, dtype, -bound,
                                                                    bound)


# ------------------------------------------------------------------------------- config
@struct.dataclass
class SlateConfig:
    """Sizes, data and schedule of one SLATE pre-training run.

    Static fields fix shapes and loop lengths; the numeric fields (learning rates, schedule
    lengths, temperatures, clipping) are pytree leaves, as in :class:`~roca_jax.config
    .TrainConfig`.
    """

    # ------------------------------------------------------------------ model (static)
    task: str = static("Navigation5x5")
    resolution: int = static(64)  # frames are resized to resolution x resolution
    num_slots: int = static(6)
    slot_size: int = static(64)
    num_iterations: int = static(5)
    #: Slot-attention iterations of a pre-initialised encoding (``init_slots`` given, for the
    #: frames after the first): 0 runs ``num_iterations``, as the paper. Each iteration from
    #: converged slots may hand objects to other slots; one keeps them best (NOTES "Fewer
    #: iterations from pre-initialised slots"). Frames started afresh (``reinit``) always
    #: run ``num_iterations``.
    preinit_iterations: int = static(0)
    slot_mlp_hidden: int = static(256)
    slot_heads: int = static(1)
    slot_epsilon: float = static(1e-8)
    #: How slot attention's iterations are differentiated: ``"full"`` (the paper's: through
    #: every iteration) or ``"implicit"`` (only through the last, from the stop-gradient of
    #: the slots before it, with the initial slots straight through; Chang et al. 2022, and
    #: BO-QSA's form), said to train more stably and bind objects better.
    slot_grad: Literal["full", "implicit"] = static("full")
    #: What slot attention's keys are computed from. ``"position"`` (the paper's): the CNN
    #: features with the position embedding added, as its values. ``"content"``: the same
    #: features without it (the same LayerNorm and MLP, applied a second time), so that a
    #: pixel goes to a slot by what is there, not where; the values keep the position, which
    #: the decoder needs. A departure from the paper, for issue 5: the trained keys of the
    #: paper's recipe carry mostly position (``experiments.slot_key_sources``).
    slot_keys: Literal["position", "content"] = static("position")
    cnn_channels: int = static(64)
    cnn_layers: int = static(4)
    cnn_kernel: int = static(5)
    vocab_size: int = static(32)
    dvae_channels: int = static(64)
    dvae_hidden_layers: int = static(6)  # 1x1 conv blocks between the 4x4 conv and the logits
    d_model: int = static(128)
    decoder_blocks: int = static(4)
    decoder_heads: int = static(4)
    ffn_multiplier: int = static(4)
    dropout: float = static(0.1)
    #: False (the OCRL code the paper used): every conv block is conv (with bias) + ReLU;
    #: True: conv without bias -> GroupNorm with one group -> ReLU (the original SLATE code).
    conv_group_norm: bool = static(False)
    #: The transformer decoder's details. ``"ocrl"`` (the OCRL code the paper used): the first
    #: block puts its LayerNorm's output into the residual stream, every residual branch's
    #: output projection (attention out, FFN out) starts at xavier gain
    #: ``(3 * decoder_blocks) ** -0.5``, the token dictionary at N(0, 1), the learned positions
    #: at a standard normal truncated to [-2, 2], the BOS token at xavier over a
    #: ``(1, 1, d)`` tensor. ``"v1"``: the decoder of configs written before this field
    #: existed (every block pre-LN with a plain residual, xavier gain 1, xavier dictionary,
    #: positions with std 0.02); a saved config without the field loads as ``"v1"``.
    decoder_variant: Literal["ocrl", "v1"] = static("ocrl")
    #: The encoder's details. ``"ocrl"``: slot attention's GRU is torch's ``GRUCell`` (one
    #: input and one recurrent matrix over the three gates, xavier and orthogonal over the
    #: whole matrix, zero biases, as the authors' ``gru_cell``), and the position embedding's
    #: 1x1 conv starts at torch's default (weights and bias uniform in ``+-1 / sqrt(4)``).
    #: ``"v1"``: flax's ``GRUCell`` (xavier and orthogonal per gate) and a xavier position
    #: embedding with a zero bias; a saved config without the field loads as ``"v1"``.
    encoder_variant: Literal["ocrl", "v1"] = static("ocrl")
    #: True: straight-through hard Gumbel samples feed the dVAE decoder; False (the paper's
    #: setting): soft Gumbel-softmax.
    hard_gumbel: bool = static(False)
    #: The arithmetic of the convolutions (the dVAE and the encoder's CNN, most of the
    #: model's work): ``"float32"`` (the paper's) or ``"bfloat16"`` (inputs and kernels cast
    #: to bfloat16, for speed on GPUs; parameters, optimizer state and everything after the
    #: convolutions stay float32).
    conv_dtype: Literal["float32", "bfloat16"] = static("float32")
    target_tokens: Literal["sample", "argmax"] = static("sample")
    #: The order in which the autoregressive decoder reads and predicts the G x G token grid:
    #: ``"rows"`` (raster order, the paper's; every committed encoder) or ``"columns"`` (the
    #: grid transposed, column by column). The paper schedule's slots settle on horizontal
    #: bands (NOTES, session 52): trained with ``"columns"``, bands that follow the decoder's
    #: order would turn vertical. Same parameter tree; ``tokens`` and ``logits`` of
    #: :meth:`Slate.__call__` are in this order.
    token_order: Literal["rows", "columns"] = static("rows")
    #: Gradient clipping norm: "inf" (the largest absolute gradient over all parameters, the
    #: authors' ``clip_grad_norm_(..., 'inf')`` default) or "l2" (global L2 norm).
    clip_norm_type: Literal["inf", "l2"] = static("inf")
    # ------------------------------------------------------------ data and loop (static)
    num_frames: int = static(300_000)  # random-policy training frames
    val_frames: int = static(2_000)  # held-out frames (independent environments)
    collect_envs: int = static(256)  # parallel environments while collecting
    batch_size: int = static(32)
    epochs: int = static(100)
    #: Training steps; 0 means ``epochs`` passes over ``num_frames`` (see :attr:`total_steps`).
    steps: int = static(0)
    steps_per_call: int = static(20)  # steps per compiled call (a scan; on the CPU one by one)
    log_every: int = static(100)
    eval_every: int = static(5_000)
    checkpoint_every: int = static(5_000)
    eval_batch: int = static(64)
    seed: int = static(0)
    # ------------------------------------------------------------------ numeric leaves
    lr_dvae: float = 3e-4
    lr_encoder: float = 1e-4
    lr_decoder: float = 3e-4
    lr_warmup_steps: float = 30_000
    lr_half_life: float = 250_000
    tau_start: float = 1.0
    tau_final: float = 0.1
    tau_steps: float = 30_000
    grad_clip: float = 0.05

    # --------------------------------------------------------------------- derived
    @property
    def total_steps(self) -> int:
        if self.steps:
            return self.steps
        return max(1, self.epochs * self.num_frames // self.batch_size)

    @property
    def token_grid(self) -> int:
        """Tokens per side: the dVAE's 4x4 stride-4 conv gives ``resolution / 4``."""
        return self.resolution // 4

    def validate(self) -> SlateConfig:
        """Raise ``ValueError`` naming the bad field; called before anything is compiled."""
        check_types(self)
        positive = ["resolution", "num_slots", "slot_size", "num_iterations", "slot_mlp_hidden",
                    "slot_heads", "cnn_channels", "cnn_layers", "cnn_kernel", "vocab_size",
                    "dvae_channels", "d_model", "decoder_blocks", "decoder_heads",
                    "ffn_multiplier", "num_frames", "val_frames", "collect_envs", "batch_size",
                    "epochs", "steps_per_call", "log_every", "eval_every", "checkpoint_every",
                    "eval_batch"]
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name}={value!r} must be a positive integer")
        for name in ("dvae_hidden_layers", "steps", "seed", "preinit_iterations"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"{name}={value!r} must be a non-negative integer")
        if self.resolution % 4:
            raise ValueError(f"resolution={self.resolution} must be a multiple of 4 (the dVAE "
                             "downsamples by 4 and its decoder upsamples by 2 twice)")
        if self.cnn_kernel % 2 == 0:
            raise ValueError(f"cnn_kernel={self.cnn_kernel} must be odd (same-size padding)")
        for size, heads in (("slot_size", "slot_heads"), ("d_model", "decoder_heads")):
            if getattr(self, size) % getattr(self, heads):
                raise ValueError(f"{size}={getattr(self, size)} is not divisible by "
                                 f"{heads}={getattr(self, heads)}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout={self.dropout!r} must lie in [0, 1)")
        for name in ("lr_dvae", "lr_encoder", "lr_decoder", "lr_warmup_steps", "tau_steps"):
            if float(getattr(self, name)) < 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be non-negative")
        for name in ("lr_half_life", "tau_start", "tau_final", "grad_clip"):
            if float(getattr(self, name)) <= 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be positive")
        return self

    def to_json(self) -> str:
        return json.dumps({f.name: getattr(self, f.name) for f in dataclasses.fields(self)},
                          indent=2)

    @classmethod
    def from_json(cls, text: str) -> SlateConfig:
        data = json.loads(text)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown SLATE config fields {unknown}; known: {sorted(known)}")
        # Written before these fields existed: keep the model those runs trained (every saved
        # config records conv_group_norm, a field since the first version).
        data.setdefault("decoder_variant", "v1")
        data.setdefault("encoder_variant", "v1")
        return cls(**data)


#: The reference's per-task table (``paper`` preset). Navigation3x3 is not in the paper; it
#: gets the 5x5 sizes with 3 slots at 32 pixels (2 objects and the background).
_SHAPES_5X5 = dict(resolution=64, num_slots=6, slot_size=64, num_iterations=5,
                   slot_mlp_hidden=256, vocab_size=32, d_model=128, num_frames=300_000)
PAPER_TASKS: dict[str, dict] = {
    "Navigation5x5": _SHAPES_5X5,
    "PushingNoAgent5x5": _SHAPES_5X5,
    "Navigation5x5MultiShape": _SHAPES_5X5,
    "Navigation5x5MultiColor": _SHAPES_5X5,
    "Navigation10x10": {**_SHAPES_5X5, "resolution": 96, "num_slots": 9},
    "Navigation3x3": {**_SHAPES_5X5, "resolution": 32, "num_slots": 3},
    "ObjectReaching": dict(resolution=64, num_slots=10, slot_size=192, num_iterations=3,
                           slot_mlp_hidden=192, vocab_size=4096, d_model=192,
                           num_frames=1_000_000),
}

#: ``quick``: a CPU-sized model and schedule (minutes), on top of the task's paper sizes.
#: Shorter schedules keep the warm-up and temperature annealing inside a short run.
QUICK = dict(
    resolution=32, slot_size=32, slot_mlp_hidden=64, cnn_channels=16, dvae_channels=32,
    dvae_hidden_layers=2, d_model=64, decoder_blocks=2, decoder_heads=2, num_iterations=3,
    num_frames=20_000, val_frames=256, batch_size=16, steps=1_500, steps_per_call=10,
    log_every=50, eval_every=250, checkpoint_every=500, eval_batch=64,
    lr_dvae=1e-3, lr_encoder=4e-4, lr_decoder=1e-3,
    lr_warmup_steps=200, lr_half_life=20_000, tau_steps=1_000,
)

PRESETS = ("paper", "quick")


def _task_sizes(task: str) -> dict:
    if task in PAPER_TASKS:
        return PAPER_TASKS[task]
    if task.startswith("ObjectReaching"):  # colour-scheme variants share the sizes
        return PAPER_TASKS["ObjectReaching"]
    raise ValueError(f"no SLATE sizes for task {task!r}; tasks with sizes: "
                     f"{', '.join(PAPER_TASKS)} (and ObjectReaching* variants)")


def make_slate_config(task: str, preset: str = "paper", **overrides) -> SlateConfig:
    """The preset's validated config for ``task`` (case and ``_`` ignored), then
    ``overrides``."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; known presets: {', '.join(PRESETS)}")
    task = envs.resolve_name(task)
    fields = {f.name for f in dataclasses.fields(SlateConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown SLATE config fields {unknown}; known: {sorted(fields)}")
    sizes = dict(_task_sizes(task))
    if preset == "quick":
        sizes.update(QUICK)
        if task == "Navigation10x10":
            sizes["resolution"] = 48
    return SlateConfig(task=task, **{**sizes, **overrides}).validate()


# ------------------------------------------------------------------------ helpers
def preprocess(frames: jax.Array, resolution: int) -> jax.Array:
    """uint8 frames ``[B, H, W, 3]`` -> float32 ``[B, resolution, resolution, 3]`` in [0, 1].

    Bicubic resize (antialiased when shrinking), clipped back to [0, 1]; a no-op resize when
    the frames already have the size."""
    x = jnp.asarray(frames).astype(jnp.float32) / 255.0
    if x.shape[-3:-1] != (resolution, resolution):
        x = jax.image.resize(x, (*x.shape[:-3], resolution, resolution, x.shape[-1]), "bicubic")
        x = jnp.clip(x, 0.0, 1.0)
    return x


def pixel_shuffle(x: jax.Array, factor: int) -> jax.Array:
    """Depth-to-space, channels-last: ``[B, H, W, C * r * r] -> [B, H * r, W * r, C]``.

    ``out[b, h * r + i, w * r + j, c] = x[b, h, w, c * r * r + i * r + j]``, torch's
    ``PixelShuffle`` channel order."""
    b, h, w, crr = x.shape
    c = crr // (factor * factor)
    x = x.reshape(b, h, w, c, factor, factor)
    x = x.transpose(0, 1, 4, 2, 5, 3)  # b, h, i, w, j, c
    return x.reshape(b, h * factor, w * factor, c)


def position_ramps(height: int, width: int) -> jax.Array:
    """``[H, W, 4]``: linear ramps north (1 -> 0 down the rows), south (0 -> 1), west
    (1 -> 0 along the columns) and east (0 -> 1)."""
    ys = jnp.linspace(0.0, 1.0, height)[:, None] * jnp.ones((1, width))
    xs = jnp.linspace(0.0, 1.0, width)[None, :] * jnp.ones((height, 1))
    return jnp.stack([1.0 - ys, ys, 1.0 - xs, xs], axis=-1)


def gumbel_softmax(key, log_probs: jax.Array, tau, hard: bool = False) -> jax.Array:
    """Gumbel-softmax over the last axis: ``softmax((log_probs + g) / tau)``, g ~ Gumbel(0, 1).

    ``hard``: the one-hot of the sample in the forward pass with the soft sample's gradient
    (straight-through)."""
    g = jax.random.gumbel(key, log_probs.shape, log_probs.dtype)
    soft = jax.nn.softmax((log_probs + g) / tau, axis=-1)
    if not hard:
        return soft
    one_hot = jax.nn.one_hot(jnp.argmax(soft, axis=-1), log_probs.shape[-1], dtype=soft.dtype)
    return soft + jax.lax.stop_gradient(one_hot - soft)


# ------------------------------------------------------------------------ modules
class ConvBlock(nn.Module):
    """Conv -> (GroupNorm with one group) -> ReLU. ``[B, H, W, C] -> [B, H', W', features]``.

    Padding keeps the size for odd kernels at stride 1; stride ``s`` with kernel ``s`` (the
    dVAE's 4x4 stride-4 conv) is unpadded, giving ``H / s``."""

    features: int
    kernel: int
    stride: int = 1
    group_norm: bool = True
    dtype: Any = jnp.float32  # the convolution's arithmetic (SlateConfig.conv_dtype)

    @nn.compact
    def __call__(self, x):
        pad = 0 if self.stride > 1 else self.kernel // 2
        x = nn.Conv(self.features, (self.kernel, self.kernel), self.stride, padding=pad,
                    use_bias=not self.group_norm, kernel_init=_kaiming, dtype=self.dtype,
                    name="conv")(x)
        if self.group_norm:
            x = nn.GroupNorm(num_groups=1, epsilon=LN_EPS, name="norm")(x)
        return nn.relu(x)


def _plain_conv(features, kernel, name, dtype=jnp.float32):
    return nn.Conv(features, (kernel, kernel), padding=kernel // 2, kernel_init=_xavier,
                   dtype=dtype, name=name)


class DVAE(nn.Module):
    """Discrete VAE over 4x4 patches.

    ``encode``: images ``[B, R, R, 3]`` -> token log-probabilities ``[B, R/4, R/4, vocab]``
    (a 4x4 stride-4 conv block to ``channels``, ``hidden_layers`` 1x1 conv blocks, a 1x1 conv
    to ``vocab`` logits, log-softmax).

    ``decode``: (soft) one-hot tokens ``[B, R/4, R/4, vocab]`` -> images ``[B, R, R, 3]``
    (unbounded; trained against [0, 1] targets).
    """

    vocab_size: int
    channels: int = 64
    hidden_layers: int = 6
    group_norm: bool = True
    dtype: Any = jnp.float32  # the convolutions' arithmetic; outputs are float32

    def setup(self):
        c, gn, dt = self.channels, self.group_norm, self.dtype
        self.enc_layers = (
            [ConvBlock(c, 4, 4, gn, dt)]
            + [ConvBlock(c, 1, 1, gn, dt) for _ in range(self.hidden_layers)]
        )
        self.enc_out = _plain_conv(self.vocab_size, 1, "enc_out", dt)
        up = []
        for _ in range(2):
            up.append([ConvBlock(c, 3, 1, gn, dt), ConvBlock(c, 1, 1, gn, dt),
                       ConvBlock(c, 1, 1, gn, dt), ConvBlock(4 * c, 1, 1, gn, dt)])
        self.dec_in = ConvBlock(c, 1, 1, gn, dt)
        self.dec_up = up
        self.dec_out = _plain_conv(3, 1, "dec_out", dt)

    def encode(self, images: jax.Array) -> jax.Array:
        x = images
        for layer in self.enc_layers:
            x = layer(x)
        return jax.nn.log_softmax(self.enc_out(x).astype(jnp.float32), axis=-1)

    def decode(self, z: jax.Array) -> jax.Array:
        x = self.dec_in(z)
        for stage in self.dec_up:
            for layer in stage:
                x = layer(x)
            x = pixel_shuffle(x, 2)
        return self.dec_out(x).astype(jnp.float32)

    def __call__(self, images, z):
        """Both halves (for ``init``): ``(log_probs, recon)``."""
        return self.encode(images), self.decode(z)


class CNNEncoder(nn.Module):
    """Full-resolution CNN with position embedding. ``[B, R, R, 3] -> [B, R, R, channels]``.

    ``layers`` convs of ``kernel`` x ``kernel`` (blocks, the last one plain), then the four
    linear position ramps mapped by a 1x1 conv (a Dense over the ramp channels) and added."""

    channels: int = 64
    layers: int = 4
    kernel: int = 5
    group_norm: bool = True
    torch_pos_init: bool = False  # torch's Conv2d default init for the position embedding
    dtype: Any = jnp.float32  # the convolutions' arithmetic; the output is float32
    #: True: return ``(features + position embedding, features)``, the second for keys that
    #: see no position (``SlateConfig.slot_keys == "content"``).
    with_content: bool = False

    @nn.compact
    def __call__(self, images):
        x = images
        for i in range(self.layers - 1):
            x = ConvBlock(self.channels, self.kernel, 1, self.group_norm, self.dtype,
                          name=f"block_{i}")(x)
        x = _plain_conv(self.channels, self.kernel, f"conv_{self.layers - 1}", self.dtype)(x)
        x = x.astype(jnp.float32)
        ramps = position_ramps(x.shape[-3], x.shape[-2])
        if self.torch_pos_init:  # kaiming_uniform(a=sqrt(5)) and bias: both +-1/sqrt(fan_in)
            init = dict(kernel_init=_uniform(0.5), bias_init=_uniform(0.5))
        else:
            init = dict(kernel_init=_xavier)
        positioned = x + nn.Dense(self.channels, name="pos_embed", **init)(ramps)
        return (positioned, x) if self.with_content else positioned


class TorchGRUCell(nn.Module):
    """torch's ``GRUCell`` as the authors initialise it: ``(h [..., D], x [..., F]) -> (h',
    h')``. One input matrix ``w_ih [F, 3D]`` and one recurrent ``w_hh [D, 3D]`` (gates r, z,
    n), xavier-uniform and orthogonal over the whole matrix, biases ``b_ih``, ``b_hh`` at 0;
    ``n = tanh(x W_in + b_in + r * (h W_hn + b_hn))``, ``h' = (1 - z) n + z h``."""

    features: int

    @nn.compact
    def __call__(self, h, x):
        d = self.features
        w_ih = self.param("w_ih", _xavier, (x.shape[-1], 3 * d))
        w_hh = self.param("w_hh", nn.initializers.orthogonal(), (d, 3 * d))
        b_ih = self.param("b_ih", nn.initializers.zeros, (3 * d,))
        b_hh = self.param("b_hh", nn.initializers.zeros, (3 * d,))
        gi, gh = x @ w_ih + b_ih, h @ w_hh + b_hh
        r = jax.nn.sigmoid(gi[..., :d] + gh[..., :d])
        z = jax.nn.sigmoid(gi[..., d:2 * d] + gh[..., d:2 * d])
        n = jnp.tanh(gi[..., 2 * d:] + r * gh[..., 2 * d:])
        h = (1.0 - z) * n + z * h
        return h, h


class SlotAttention(nn.Module):
    """Iterative slot attention (Locatello et al.) with a GRU update and a residual MLP.

    ``inputs: [B, N, F]``, ``slots: [B, K, D]`` (their initial values), ``iterations``
    (optional int ``[B]``, each in ``[1, num_iterations]``: image b's slots stop changing
    after ``iterations[b]`` iterations, and its attention is that of its last one)
    ``key_inputs`` (optional ``[B, N, F]``): what the keys are computed from, through the same
    LayerNorm (default: ``inputs``, which the values always come from)
    -> ``(slots [B, K, D], attention [B, K, N])``.

    Keys are scaled by ``(D / heads) ** -0.5``; the softmax runs over slots (and heads jointly);
    the weighted mean adds ``epsilon`` to the attention before normalising over inputs. The
    attention of the last iteration (summed over heads: per input a distribution over slots)
    is returned and sown as ``intermediates/attention``.
    """

    slot_size: int
    mlp_hidden: int
    num_iterations: int
    num_heads: int = 1
    epsilon: float = 1e-8
    torch_gru: bool = False  # TorchGRUCell instead of flax's GRUCell
    #: True: gradients pass only through the last iteration, which starts from the
    #: stop-gradient of the slots before it plus the straight-through initial slots
    #: (``sg(z) + (z0 - sg(z0))``, an exact zero added forward: implicit differentiation of
    #: the fixed point as BO-QSA writes it); False: through every iteration. The forward
    #: values are the same. The cut is at iteration ``num_iterations``, also for images that
    #: stop earlier by ``iterations`` (pre-initialised encoding, which no loss differentiates).
    implicit_grad: bool = False

    @nn.compact
    def __call__(self, inputs, slots, iterations=None, key_inputs=None):
        b, n, _ = inputs.shape
        k_slots, d, h = slots.shape[1], self.slot_size, self.num_heads
        norm_inputs = nn.LayerNorm(epsilon=LN_EPS, name="norm_inputs")
        inputs = norm_inputs(inputs)
        key_inputs = inputs if key_inputs is None else norm_inputs(key_inputs)
        keys = nn.Dense(d, use_bias=False, kernel_init=_xavier, name="project_k")(key_inputs)
        values = nn.Dense(d, use_bias=False, kernel_init=_xavier, name="project_v")(inputs)
        keys = keys.reshape(b, n, h, d // h) * (d // h) ** -0.5
        values = values.reshape(b, n, h, d // h)
        norm_slots = nn.LayerNorm(epsilon=LN_EPS, name="norm_slots")
        norm_mlp = nn.LayerNorm(epsilon=LN_EPS, name="norm_mlp")
        project_q = nn.Dense(d, use_bias=False, kernel_init=_xavier, name="project_q")
        gru = (TorchGRUCell(d, name="gru") if self.torch_gru
               else nn.GRUCell(d, kernel_init=_xavier, name="gru"))
        mlp_in = nn.Dense(self.mlp_hidden, kernel_init=_kaiming, name="mlp_in")
        mlp_out = nn.Dense(d, kernel_init=_xavier, name="mlp_out")

        attn = None
        initial = slots
        for i in range(self.num_iterations):
            if self.implicit_grad and i == self.num_iterations - 1 and i > 0:
                slots = (jax.lax.stop_gradient(slots)  # + an exact zero, forward
                         + (initial - jax.lax.stop_gradient(initial)))
            prev = slots
            q = project_q(norm_slots(slots)).reshape(b, k_slots, h, d // h)
            logits = jnp.einsum("bnhe,bkhe->bnhk", keys, q)
            new_attn = jax.nn.softmax(logits.reshape(b, n, h * k_slots), axis=-1)
            new_attn = new_attn.reshape(b, n, h, k_slots)
            weights = new_attn + self.epsilon
            weights = weights / jnp.sum(weights, axis=1, keepdims=True)
            updates = jnp.einsum("bnhk,bnhe->bkhe", weights, values).reshape(b, k_slots, d)
            slots, _ = gru(prev.reshape(b * k_slots, d), updates.reshape(b * k_slots, d))
            slots = slots.reshape(b, k_slots, d)
            slots = slots + mlp_out(nn.relu(mlp_in(norm_mlp(slots))))
            if iterations is None or i == 0:
                attn = new_attn
            else:  # images past their own count keep their slots and attention
                active = jnp.reshape(i < iterations, (b, 1, 1))
                slots = jnp.where(active, slots, prev)
                attn = jnp.where(active[..., None], new_attn, attn)
        attention = jnp.sum(attn, axis=2).transpose(0, 2, 1)  # [B, K, N]
        self.sow("intermediates", "attention", attention)
        return slots, attention


class SlotEncoder(nn.Module):
    """Images -> slots. ``images [B, R, R, 3]``, ``init_slots [B, K, D]`` or None
    -> ``(slots [B, K, D], attention [B, K, R * R])``.

    CNN features (flattened to ``R * R`` inputs) pass LayerNorm + MLP, then slot attention.
    Without ``init_slots`` the slots start at ``mu + exp(log_sigma) * N(0, 1)`` (one learned
    ``mu``, ``log_sigma`` shared by all slots; noise from the ``"slots"`` rng stream); with
    them, slot attention starts from the given slots (slot pre-initialisation), except in the
    images where ``reinit [B]`` (bool, optional) is True, which start from a fresh draw (for
    frames that begin an episode). ``fresh [B]`` (bool, optional) marks images whose
    ``init_slots`` are themselves a random draw (the caller's): like ``reinit`` ones they run
    ``num_iterations``, not ``preinit_iterations``, but from the given slots.
    """

    num_slots: int
    slot_size: int
    mlp_hidden: int
    num_iterations: int
    num_heads: int = 1
    epsilon: float = 1e-8
    cnn_channels: int = 64
    cnn_layers: int = 4
    cnn_kernel: int = 5
    group_norm: bool = True
    variant: str = "ocrl"  # SlateConfig.encoder_variant
    preinit_iterations: int = 0  # SlateConfig.preinit_iterations
    conv_dtype: Any = jnp.float32  # SlateConfig.conv_dtype
    implicit_grad: bool = False  # SlateConfig.slot_grad == "implicit"
    content_keys: bool = False  # SlateConfig.slot_keys == "content"

    @nn.compact
    def __call__(self, images, init_slots=None, reinit=None, fresh=None):
        ocrl = self.variant == "ocrl"
        x = CNNEncoder(self.cnn_channels, self.cnn_layers, self.cnn_kernel, self.group_norm,
                       torch_pos_init=ocrl, dtype=self.conv_dtype,
                       with_content=self.content_keys, name="cnn")(images)
        x, content = x if self.content_keys else (x, None)
        b = x.shape[0]
        input_norm = nn.LayerNorm(epsilon=LN_EPS, name="input_norm")
        mlp_in = nn.Dense(self.cnn_channels, kernel_init=_kaiming, name="input_mlp_in")
        mlp_out = nn.Dense(self.cnn_channels, kernel_init=_xavier, name="input_mlp_out")

        def features(x):
            x = input_norm(x.reshape(b, -1, x.shape[-1]))
            return mlp_out(nn.relu(mlp_in(x)))

        x = features(x)
        key_inputs = None if content is None else features(content)
        # torch's xavier_uniform on a (1, 1, D) parameter: bound sqrt(6 / (D + D)).
        init = _uniform(math.sqrt(3.0 / self.slot_size))
        mu = self.param("slot_mu", init, (1, 1, self.slot_size))
        log_sigma = self.param("slot_log_sigma", init, (1, 1, self.slot_size))
        def draw():
            noise = jax.random.normal(self.make_rng("slots"), (b, self.num_slots,
                                                               self.slot_size))
            return mu + jnp.exp(log_sigma) * noise

        if init_slots is None:
            slots = draw()
        else:
            expected = (b, self.num_slots, self.slot_size)
            if tuple(init_slots.shape) != expected:
                raise ValueError(f"init_slots has shape {tuple(init_slots.shape)}; expected "
                                 f"{expected} (batch, num_slots, slot_size)")
            slots = init_slots.astype(jnp.float32)
            if reinit is not None:
                slots = jnp.where(jnp.reshape(reinit, (b, 1, 1)), draw(), slots)
        iterations, steps = None, self.num_iterations
        if init_slots is not None and self.preinit_iterations not in (0, self.num_iterations):
            steps = max(self.num_iterations, self.preinit_iterations)
            iterations = jnp.full((b,), self.preinit_iterations, jnp.int32)
            for started_afresh in (reinit, fresh):
                if started_afresh is not None:
                    iterations = jnp.where(jnp.reshape(started_afresh, (b,)),
                                           self.num_iterations, iterations)
        return SlotAttention(self.slot_size, self.mlp_hidden, steps, self.num_heads,
                             self.epsilon, torch_gru=ocrl, implicit_grad=self.implicit_grad,
                             name="slot_attention")(x, slots, iterations, key_inputs)


class MultiHeadAttention(nn.Module):
    """``q: [B, Lq, d]``, ``kv: [B, Lk, d]``, ``mask: [Lq, Lk]`` bool (True = may attend) or
    None -> ``[B, Lq, d]``. Bias-free projections; dropout on the attention weights and on the
    output."""

    d_model: int
    num_heads: int
    dropout: float = 0.0
    out_gain: float = 1.0  # xavier gain of the output projection

    @nn.compact
    def __call__(self, q, kv, mask=None, deterministic=True):
        d, h = self.d_model, self.num_heads
        dense = lambda name, init=_xavier: nn.Dense(d, use_bias=False, kernel_init=init,
                                                    name=name)
        b, lq, lk = q.shape[0], q.shape[1], kv.shape[1]
        qh = dense("q")(q).reshape(b, lq, h, d // h) * (d // h) ** -0.5
        kh = dense("k")(kv).reshape(b, lk, h, d // h)
        vh = dense("v")(kv).reshape(b, lk, h, d // h)
        logits = jnp.einsum("bqhe,bkhe->bhqk", qh, kh)
        if mask is not None:
            logits = jnp.where(mask, logits, -jnp.inf)
        weights = jax.nn.softmax(logits, axis=-1)
        weights = nn.Dropout(self.dropout)(weights, deterministic=deterministic)
        out = jnp.einsum("bhqk,bkhe->bqhe", weights, vh).reshape(b, lq, d)
        out = dense("o", _xavier_gain(self.out_gain))(out)
        return nn.Dropout(self.dropout)(out, deterministic=deterministic)


class DecoderBlock(nn.Module):
    """Pre-LN block: causal self-attention, cross-attention to the slots, FFN (4 x d_model,
    ReLU, dropout), each residual. ``x: [B, L, d]``, ``slots: [B, K, d]`` -> ``[B, L, d]``.

    ``norm_input``: the self-attention's LayerNorm output replaces ``x`` in the residual stream
    (the first block of the OCRL decoder); ``gain``: xavier gain of the residual branches'
    output projections."""

    d_model: int
    num_heads: int
    ffn_multiplier: int = 4
    dropout: float = 0.1
    gain: float = 1.0
    norm_input: bool = False

    @nn.compact
    def __call__(self, x, slots, deterministic=True):
        causal = jnp.tril(jnp.ones((x.shape[1], x.shape[1]), bool))
        y = nn.LayerNorm(epsilon=LN_EPS, name="self_attn_norm")(x)
        if self.norm_input:
            x = y
        x = x + MultiHeadAttention(self.d_model, self.num_heads, self.dropout, self.gain,
                                   name="self_attn")(y, y, causal, deterministic)
        y = nn.LayerNorm(epsilon=LN_EPS, name="cross_attn_norm")(x)
        x = x + MultiHeadAttention(self.d_model, self.num_heads, self.dropout, self.gain,
                                   name="cross_attn")(y, slots, None, deterministic)
        y = nn.LayerNorm(epsilon=LN_EPS, name="ffn_norm")(x)
        y = nn.Dense(self.ffn_multiplier * self.d_model, kernel_init=_kaiming, name="ffn_in")(y)
        y = nn.Dense(self.d_model, kernel_init=_xavier_gain(self.gain), name="ffn_out")(nn.relu(y))
        return x + nn.Dropout(self.dropout)(y, deterministic=deterministic)


class OneHotEmbed(nn.Module):
    """``nn.Embed``'s parameter (``embedding [num_embeddings, features]``) and lookup, as a
    product with the tokens' one-hot rows. The values are the same (each output row is one
    table row times 1, at full float32 precision), but its gradient is a matrix product
    instead of the scatter-add a gather's gradient is, which XLA's deterministic GPU
    kernels serialise."""

    num_embeddings: int
    features: int
    embedding_init: Any = nn.initializers.normal(1.0)

    @nn.compact
    def __call__(self, tokens: jax.Array) -> jax.Array:
        table = self.param("embedding", self.embedding_init,
                           (self.num_embeddings, self.features))
        one_hot = jax.nn.one_hot(tokens, self.num_embeddings, dtype=table.dtype)
        return jnp.matmul(one_hot, table, precision=jax.lax.Precision.HIGHEST)


class TokenDecoder(nn.Module):
    """Autoregressive transformer over the dVAE's tokens, conditioned on projected slots.

    ``tokens: [B, N]`` int (the hard tokens in raster order), ``slots: [B, K, d_model]``
    -> logits ``[B, N, vocab]``, where position ``i`` predicts token ``i`` from BOS and tokens
    ``< i`` (the input is ``[BOS, tokens[:-1]]`` plus learned positions, with dropout).

    ``variant``: ``"ocrl"`` or ``"v1"``, see :attr:`SlateConfig.decoder_variant`."""

    vocab_size: int
    num_tokens: int
    d_model: int
    num_blocks: int = 4
    num_heads: int = 4
    ffn_multiplier: int = 4
    dropout: float = 0.1
    variant: str = "ocrl"

    @nn.compact
    def __call__(self, tokens, slots, deterministic=True):
        b, n = tokens.shape
        d = self.d_model
        ocrl = self.variant == "ocrl"
        if ocrl:
            # torch's defaults: Embedding N(0, 1); trunc_normal_ (a standard normal cut at
            # +-2, as jax's truncated_normal(1.0)); xavier on a (1, 1, d) tensor: fans d, d.
            dict_init = nn.initializers.normal(1.0)
            pos_init = nn.initializers.truncated_normal(1.0)
            bos_init = _uniform(math.sqrt(3.0 / d))
            gain = (3 * self.num_blocks) ** -0.5
        else:
            dict_init, pos_init, bos_init = (_xavier, nn.initializers.truncated_normal(0.02),
                                             _xavier)
            gain = 1.0
        embed = OneHotEmbed(self.vocab_size, d, embedding_init=dict_init,
                            name="dictionary")(tokens[:, :-1])
        bos = self.param("bos", bos_init, (1, 1, d))
        x = jnp.concatenate([jnp.broadcast_to(bos, (b, 1, d)), embed], axis=1)
        pos = self.param("positions", pos_init, (1, self.num_tokens, d))
        x = nn.Dropout(self.dropout)(x + pos[:, :n], deterministic=deterministic)
        for i in range(self.num_blocks):
            x = DecoderBlock(d, self.num_heads, self.ffn_multiplier, self.dropout, gain,
                             norm_input=ocrl and i == 0, name=f"block_{i}")(x, slots,
                                                                           deterministic)
        x = nn.LayerNorm(epsilon=LN_EPS, name="final_norm")(x)
        return nn.Dense(self.vocab_size, use_bias=False, kernel_init=_xavier, name="out")(x)


class Slate(nn.Module):
    """The whole model. Top-level parameter groups (one optimizer each): ``dvae``;
    ``encoder`` and ``slot_proj`` (the encoder group); ``decoder``.

    rng streams: ``"gumbel"`` (dVAE samples), ``"slots"`` (random slot init), ``"dropout"``.
    """

    config: SlateConfig

    def setup(self):
        c = self.config
        conv_dtype = jnp.dtype(c.conv_dtype)
        self.dvae = DVAE(c.vocab_size, c.dvae_channels, c.dvae_hidden_layers, c.conv_group_norm,
                         conv_dtype)
        self.encoder = SlotEncoder(c.num_slots, c.slot_size, c.slot_mlp_hidden,
                                   c.num_iterations, c.slot_heads, c.slot_epsilon,
                                   c.cnn_channels, c.cnn_layers, c.cnn_kernel,
                                   c.conv_group_norm, c.encoder_variant,
                                   c.preinit_iterations, conv_dtype,
                                   c.slot_grad == "implicit",
                                   c.slot_keys == "content")
        self.slot_proj = nn.Dense(c.d_model, use_bias=False, kernel_init=_xavier)
        self.decoder = TokenDecoder(c.vocab_size, c.token_grid ** 2, c.d_model,
                                    c.decoder_blocks, c.decoder_heads, c.ffn_multiplier,
                                    c.dropout, c.decoder_variant)

    def __call__(self, images, tau, train: bool = True, init_slots=None):
        """``images [B, R, R, 3]`` in [0, 1] -> dict of ``log_probs [B, G, G, V]``,
        ``recon [B, R, R, 3]``, ``tokens [B, G * G]`` (hard, detached; in
        ``config.token_order``), ``logits [B, G * G, V]``, ``slots [B, K, D]``,
        ``attention [B, K, R * R]`` (G = R / 4)."""
        c = self.config
        b = images.shape[0]
        log_probs = self.dvae.encode(images)
        z = gumbel_softmax(self.make_rng("gumbel"), log_probs, tau, c.hard_gumbel)
        recon = self.dvae.decode(z)
        if c.target_tokens == "sample":
            g = jax.random.gumbel(self.make_rng("gumbel"), log_probs.shape, log_probs.dtype)
            tokens = jnp.argmax(log_probs + g, axis=-1)
        else:
            tokens = jnp.argmax(log_probs, axis=-1)
        if c.token_order == "columns":
            tokens = jnp.swapaxes(tokens, 1, 2)
        tokens = jax.lax.stop_gradient(tokens.reshape(b, -1))
        slots, attention = self.encoder(images, init_slots)
        logits = self.decoder(tokens, self.slot_proj(slots), deterministic=not train)
        return dict(log_probs=log_probs, recon=recon, tokens=tokens, logits=logits,
                    slots=slots, attention=attention)

    def encode(self, images, init_slots=None, reinit=None, fresh=None):
        """Encoder only: ``(slots [B, K, D], attention [B, K, R * R])``."""
        return self.encoder(images, init_slots, reinit, fresh)


def make_model(config: SlateConfig) -> Slate:
    return Slate(config)


def init_params(config: SlateConfig, key) -> dict:
    """Parameters ``{"params": {"dvae", "encoder", "slot_proj", "decoder"}}``.

    Compiled as one program: flax's ``init`` runs the whole forward pass, which op by op
    (each primitive dispatched and compiled on its own) takes twice as long on a CPU."""
    r = config.resolution
    images = jnp.zeros((1, r, r, 3), jnp.float32)

    def init(key):
        k_params, k_gumbel, k_slots = jax.random.split(key, 3)
        return make_model(config).init(
            {"params": k_params, "gumbel": k_gumbel, "slots": k_slots}, images, 1.0, False
        )

    return jax.jit(init)(key)


# ------------------------------------------------------------------- encoder interface
def encode(params, images, key, init_slots=None, *, config: SlateConfig,
           return_attention: bool = False, reinit=None, fresh=None):
    """Slots of a batch of frames: the frozen encoder ROCA reads the world through.

    ``images``: uint8 ``[batch..., H, W, 3]`` (any size; resized to ``config.resolution``);
    ``key``: the random slot initialisation (unused, and may be None, when ``init_slots`` is
    given);
    ``init_slots``: ``[batch..., K, D]`` replacing the random initialisation -- pass the
    previous frame's slots to keep each slot on the same object (slot pre-initialisation);
    ``reinit``: optional bool ``[batch...]`` with ``init_slots``: where True the random
    initialisation is used after all (frames that start an episode; needs ``key``);
    ``fresh``: optional bool ``[batch...]`` with ``init_slots``: where True the given slots
    are a random draw of the caller's (``mu + exp(log_sigma) * N(0, 1)``), so slot attention
    runs the random start's ``num_iterations`` from them even where ``preinit_iterations``
    sets another count for pre-initialised frames.

    Returns ``slots [batch..., K, D]`` and, with ``return_attention``, also the last slot
    attention iteration as maps ``[batch..., K, R, R]`` (per pixel a distribution over slots).
    Jittable; no dropout or Gumbel noise is involved.
    """
    images = jnp.asarray(images)
    batch = images.shape[:-3]
    flat = preprocess(images.reshape(-1, *images.shape[-3:]), config.resolution)
    if init_slots is not None:
        init_slots = jnp.asarray(init_slots)
        expected = (*batch, config.num_slots, config.slot_size)
        if tuple(init_slots.shape) != expected:
            raise ValueError(f"init_slots has shape {tuple(init_slots.shape)}; expected "
                             f"{expected} (batch..., num_slots, slot_size)")
        init_slots = init_slots.reshape(-1, config.num_slots, config.slot_size)
        if reinit is not None:
            reinit = jnp.asarray(reinit)
            if tuple(reinit.shape) != tuple(batch):
                raise ValueError(f"reinit has shape {tuple(reinit.shape)}; expected {batch}")
            if key is None:
                raise ValueError("encode needs a key when reinit is given")
            reinit = reinit.reshape(-1)
        if fresh is not None:
            fresh = jnp.asarray(fresh)
            if tuple(fresh.shape) != tuple(batch):
                raise ValueError(f"fresh has shape {tuple(fresh.shape)}; expected {batch}")
            fresh = fresh.reshape(-1)
    elif reinit is not None or fresh is not None:
        raise ValueError("reinit and fresh only apply together with init_slots")
    elif key is None:
        raise ValueError("encode needs a key for the random slot initialisation when "
                         "init_slots is None")
    rngs = {} if key is None else {"slots": key}
    slots, attention = make_model(config).apply(params, flat, init_slots, reinit, fresh,
                                                method=Slate.encode, rngs=rngs)
    slots = slots.reshape(*batch, config.num_slots, config.slot_size)
    if not return_attention:
        return slots
    r = config.resolution
    return slots, attention.reshape(*batch, config.num_slots, r, r)


#: :func:`encode` compiled (``config`` and ``return_attention`` static); one compilation per
#: config and input shape, shared by every caller in the process.
encode_jit = jax.jit(encode, static_argnames=("config", "return_attention"))


def attention_maps(attention: jax.Array, height: int, width: int) -> jax.Array:
    """Attention maps ``[B, K, R, R]`` resized (bilinear) to ``[B, K, height, width]``."""
    b, k = attention.shape[:2]
    if attention.shape[-2:] == (height, width):
        return attention
    return jax.image.resize(attention, (b, k, height, width), "linear")


def attention_labels(attention: jax.Array, height: int, width: int) -> jax.Array:
    """Per-pixel slot index at image resolution: attention maps ``[B, K, R, R]`` are resized
    (bilinear, :func:`attention_maps`) to ``[B, K, height, width]`` and the argmax over slots
    taken -> int32 ``[B, height, width]``."""
    return jnp.argmax(attention_maps(attention, height, width), axis=1).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class SlateEncoder:
    """A frozen SLATE encoder bound to its config and parameters, for the ROCA trainer.

    ``encoder(images_uint8 [B, H, W, 3], key, init_slots=None) -> slots [B, K, D]``; build it
    with :meth:`from_task` (finds the pre-trained checkpoint by task name) or from a run
    folder with :meth:`from_run_dir`.
    """

    config: SlateConfig
    params: dict

    @property
    def num_slots(self) -> int:
        return self.config.num_slots

    @property
    def slot_dim(self) -> int:
        return self.config.slot_size

    def __call__(self, images, key, init_slots=None, reinit=None):
        """Jittable (it is :func:`encode`); called outside jit it runs compiled."""
        return encode_jit(self.params, images, key, init_slots, config=self.config,
                          reinit=reinit)

    def with_attention(self, images, key, init_slots=None):
        """``(slots [B, K, D], attention maps [B, K, R, R])``."""
        return encode_jit(self.params, images, key, init_slots, config=self.config,
                          return_attention=True)

    @classmethod
    def from_run_dir(cls, run_dir: str) -> SlateEncoder:
        from roca_jax.pretrain import load_params

        config, params = load_params(run_dir)
        return cls(config, params)

    @classmethod
    def from_task(cls, task: str, preset: str | None = None) -> SlateEncoder:
        """The pre-trained encoder of ``task`` (``preset``: only a checkpoint of that SLATE
        preset; see :func:`roca_jax.pretrain.find_checkpoint`)."""
        from roca_jax.pretrain import find_checkpoint

        return cls.from_run_dir(find_checkpoint(task, preset))
