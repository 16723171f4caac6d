"""Shapes2D observations rendered by a Pallas (Triton, GPU) kernel that writes 32-bit words.

``render_batch_pallas(env, states)`` equals ``jax.vmap(lambda s: env.render(s, params))(states)``
(uint8 ``(N, 10w, 10w, 3)``) but never stores single bytes: four pixels ``P0..P3`` (each a
word ``0x00BBGGRR``, red in the lowest byte) are exactly three little-endian output words

    W0 = P0 | P1 << 24,   W1 = P1 >> 8 | P2 << 16,   W2 = P2 >> 16 | P3 << 8,

so the image of one environment is ``3 * (10w)**2 / 4`` uint32 words, and a bitcast to bytes
plus a reshape (both free) gives the ``(10w, 10w, 3)`` image.

Two steps:

1. plain ``jax.numpy`` (one small XLA fusion) builds, per environment, the row bitsets of
   every object: ``rows[e, i, y, h]`` is bits ``32h .. 32h + 31`` of the set of columns ``x``
   of image row ``y`` that object ``i`` covers (its 11-bit mask row shifted to its column,
   0 outside its mask rows or when the object is inactive), and the packed colours
   ``(N, n)``. Same rules as ``Shapes2D._paint``: object ``i``'s mask is anchored at pixel
   ``(10 row_i, 10 col_i)``, and columns past the border are never read (clipping);
2. the kernel: flat 1-D grid, each program a block of ``block`` consecutive elements of the
   flattened batch (no padding per environment, so no work is wasted on power-of-2 padding).

   ``mode="groups"`` (default): an element is one group of four pixels; it evaluates
   ``P0..P3`` (per pixel and object: one table load, an AND with the pixel's column bit, a
   select; later objects win) and stores ``W0, W1, W2`` at words ``3f, 3f + 1, 3f + 2``
   (three stride-3 stores). ``mode="words"``: an element is one output word ``j`` (group
   ``g = j // 3``, ``k = j % 3``); it evaluates pixels ``4g + k`` and ``4g + k + 1`` and stores
   ``W = P_a >> 8k | P_b << (24 - 8k)`` contiguously (1.5x the pixel work, unit-stride stores).

Only what the Pallas Triton lowering handles is used: ``program_id``, ``iota``, elementwise
integer arithmetic (uint32 ``//`` and ``-``, shifts, ``&``, ``|``, compares, ``where``,
``minimum``) and ref reads / writes indexed by one int32 index array of the (power-of-2) block
size, which lower to ``tt.load`` / ``tt.store`` of computed pointers. No masks: the tail
program clamps its element index to the last element, so its surplus lanes recompute and
store the last element's words again (same address, same value). ``compiler_params`` is the
Triton ``CompilerParams``, which also selects the Triton backend (recent jax lowers a plain
``pl.pallas_call`` on GPU with Mosaic GPU otherwise).

Limits: the flat word index is int32, so ``N * 3 * (10w)**2 / 4 < 2**31`` (about 1.1M
environments at 5x5, 286k at 10x10).
"""

from __future__ import annotations

import functools
from typing import Literal

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pltriton

from envs.shapes2d import CELL, MASK_BITS, MASK_SIZE, Shapes2D, Shapes2DState, packed_colors

Mode = Literal["groups", "words"]

def row_bitsets(env: Shapes2D, state: Shapes2DState) -> jax.Array:
    """uint32 ``(n, 10w, nw)`` for one environment, ``nw = ceil(10w / 32)``.

    Bit ``b`` of ``[i, y, h]`` is set iff object ``i`` covers pixel ``(y, 32h + b)``: its mask
    row ``y - 10 row_i`` (the same 11-bit words as ``Shapes2D._paint``) shifted left by
    ``10 col_i``; all zero for an inactive object. Bits at columns ``>= 10w`` may be set (the
    mask spilling past the right border) and are never read.
    """
    size = env.image_size
    nw = -(-size // 32)
    y = jnp.arange(size, dtype=jnp.int32)
    dy = y[None, :] - CELL * state.positions[:, :1]  # (n, H)
    inside = (dy >= 0) & (dy < MASK_SIZE) & state.active[:, None]
    table = jnp.asarray(MASK_BITS.reshape(-1), jnp.uint32)  # (9 * 11,)
    idx = state.shapes[:, None] * MASK_SIZE + jnp.clip(dy, 0, MASK_SIZE - 1)
    mask_row = jnp.where(inside, table[idx], jnp.uint32(0))  # (n, H)
    # Shift of the mask row's bit 0 within word h: 10 col - 32 h (negative: right shift).
    s = CELL * state.positions[:, 1:2] - 32 * jnp.arange(nw, dtype=jnp.int32)[None, :]  # (n, nw)
    s = s[:, None, :]
    m = mask_row[:, :, None]
    left = jnp.where(s < 32, m << jnp.clip(s, 0, 31).astype(jnp.uint32), jnp.uint32(0))
    right = jnp.where(-s < 32, m >> jnp.clip(-s, 0, 31).astype(jnp.uint32), jnp.uint32(0))
    return jnp.where(s >= 0, left, right)


def _kernel(rows_ref, colors_ref, out_ref, *, n: int, size: int, block: int, mode: Mode,
            num_elements: int):
    """One program: elements ``pid * block .. + block - 1`` of the flat batch (clamped)."""
    nw = -(-size // 32)
    groups = size * size // 4  # groups of four pixels per environment
    per_env = groups if mode == "groups" else 3 * groups
    plane = size * nw  # table words per object

    pid = pl.program_id(0)
    f = pid * block + jax.lax.iota(jnp.int32, block)
    f = jnp.minimum(f, num_elements - 1)
    fu = f.astype(jnp.uint32)
    e = fu // jnp.uint32(per_env)  # environment of each element
    j = fu - e * jnp.uint32(per_env)  # group (or word) within its environment
    e = e.astype(jnp.int32)

    color_base = e * n
    colors = [colors_ref[color_base + i] for i in range(n)]
    row_base = e * (n * plane)

    def pixel(q):
        """Packed colour of pixel ``q`` (uint32 index array) of each element's environment."""
        y = q // jnp.uint32(size)
        x = q - y * jnp.uint32(size)
        addr = row_base + (y * jnp.uint32(nw) + (x >> 5)).astype(jnp.int32)
        bit = jnp.uint32(1) << (x & jnp.uint32(31))
        value = jnp.zeros((block,), jnp.uint32)
        for i in range(n):  # index order: a later object paints over an earlier one
            row = rows_ref[addr + i * plane]
            value = jnp.where((row & bit) != 0, colors[i], value)
        return value

    if mode == "groups":
        q0 = j * jnp.uint32(4)
        p0, p1, p2, p3 = (pixel(q0 + jnp.uint32(k)) for k in range(4))
        o = 3 * f
        out_ref[o] = p0 | (p1 << 24)
        out_ref[o + 1] = (p1 >> 8) | (p2 << 16)
        out_ref[o + 2] = (p2 >> 16) | (p3 << 8)
    else:
        g = j // jnp.uint32(3)
        k = j - g * jnp.uint32(3)
        qa = g * jnp.uint32(4) + k
        pa = pixel(qa)
        pb = pixel(qa + jnp.uint32(1))
        k8 = k * jnp.uint32(8)
        out_ref[f] = (pa >> k8) | (pb << (jnp.uint32(24) - k8))


@functools.partial(jax.jit, static_argnums=0,
                   static_argnames=("interpret", "block", "num_warps", "mode"))
def render_batch_pallas(env: Shapes2D, states: Shapes2DState, params=None, *,
                        interpret: bool = False, block: int = 1024, num_warps: int = 4,
                        mode: Mode = "groups") -> jax.Array:
    """uint8 ``(N, 10w, 10w, 3)``: ``env.render`` of each of the ``N`` batched ``states``.

    Args:
        env: the Shapes2D task (static).
        states: a ``Shapes2DState`` with a leading batch axis ``N``.
        params: unused (rendering does not depend on it), for the ``render`` signature.
        interpret: run the kernel in Pallas interpret mode (CPU testing).
        block: elements (groups of four pixels, or words) per program; a power of 2.
        num_warps: Triton warps per program.
        mode: ``"groups"`` (four pixels -> three words, stride-3 stores) or ``"words"``
            (one word per element, two pixels each, unit-stride stores).
    """
    del params
    if block <= 0 or block & (block - 1):
        raise ValueError(f"block={block} must be a power of 2")
    if mode not in ("groups", "words"):
        raise ValueError(f"mode={mode!r} is not one of 'groups', 'words'")
    size, n = env.image_size, env.num_objects
    num_envs = states.positions.shape[0]
    groups = size * size // 4
    num_words = num_envs * 3 * groups
    if num_words >= 2**31:
        raise ValueError(f"{num_envs} environments need {num_words} words, over int32 indexing")
    rows = jax.vmap(lambda s: row_bitsets(env, s))(states).reshape(-1)
    colors = packed_colors(states).reshape(-1)
    num_elements = num_envs * groups if mode == "groups" else num_words
    kernel = functools.partial(_kernel, n=n, size=size, block=block, mode=mode,
                               num_elements=num_elements)
    words = pl.pallas_call(
        kernel,
        out_shape=jax.ShapeDtypeStruct((num_words,), jnp.uint32),
        grid=(pl.cdiv(num_elements, block),),
        compiler_params=pltriton.CompilerParams(num_warps=num_warps, num_stages=1),
        interpret=interpret,
    )(rows, colors)
    return jax.lax.bitcast_convert_type(words, jnp.uint8).reshape(num_envs, size, size, 3)
