"""Shapes2D grid worlds (Navigation, PushingNoAgent) in pure jax.numpy.

Reproduces the authors' environment pixel for pixel (``shared/REFERENCE.md`` section 1):

* a ``w x w`` grid, 10 pixels per cell, a ``(10w, 10w, 3)`` uint8 image on black;
* object ``i`` has shape ``i % 8`` and colour ``i % 8``; the last object is the static goal;
* each shape is an 11x11 mask anchored at its cell's top-left pixel (three shapes spill one
  pixel into the next cell), painted in index order (a later index overwrites an earlier one)
  and clipped at the image border;
* action ``a`` moves object ``a // 4`` in direction ``a % 4``: 0 down, 1 left, 2 up, 3 right.

Rules: see :meth:`Shapes2D.step_env` and the module-level ``RULES`` description.

Actions outside ``0 .. 4 * (n - 1) - 1`` are a caller bug that jitted code cannot report;
the functional ``step`` treats them as a move of no object (only the step reward applies).
The gymnasium adapters (``envs.gym``) check actions on the host and raise ``ValueError``.
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.environment import Environment
from envs.spaces import Box, Discrete

CELL = 10
MASK_SIZE = 11
#: Draw vmapped batches with the Pallas kernel on CUDA GPUs (see ``Shapes2D.render``).
PALLAS_RENDER = True

_MASK_ROWS = {
    "circle": [
        "...####....",
        ".########..",
        ".########..",
        "##########.",
        "##########.",
        "##########.",
        "##########.",
        ".########..",
        ".########..",
        "...####....",
        "...........",
    ],
    "triangle": [
        "....##.....",
        "....##.....",
        "...####....",
        "...####....",
        "...####....",
        "..######...",
        "..######...",
        ".########..",
        ".########..",
        "##########.",
        "...........",
    ],
    "square": ["##########."] * 10 + ["..........."],
    "parallelogram": [
        "#####......",
        ".#####.....",
        "..####.....",
        "..#####....",
        "...####....",
        "...#####...",
        "....####...",
        "....#####..",
        ".....####..",
        ".....#####.",
        "...........",
    ],
    "cross": ["....##....."] * 4 + ["##########."] * 2 + ["....##....."] * 4 + ["..........."],
    "diamond": [
        ".....#.....",
        "....###....",
        "...#####...",
        "..#######..",
        ".#########.",
        "###########",
        ".#########.",
        "..#######..",
        "...#####...",
        "....###....",
        ".....#.....",
    ],
    "pentagon": [
        ".....#.....",
        "....###....",
        "...#####...",
        "..#######..",
        ".#########.",
        "###########",
        ".#########.",
        ".#########.",
        "..#######..",
        "..#######..",
        "...#####...",
    ],
    "scalene_triangle": [
        ".....#.....",
        ".....##....",
        "....####...",
        "....#####..",
        "...#######.",
        "...########",
        "..#######..",
        "..#####....",
        ".####......",
        ".##........",
        "#..........",
    ],
}

SHAPE_NAMES = tuple(_MASK_ROWS)
BLANK = len(SHAPE_NAMES)  # index of the empty mask, used for cells without an object

#: ``(9, 11, 11)`` bool: the eight shapes in index order, then an empty mask.
MASKS = np.stack(
    [np.array([[ch == "#" for ch in row] for row in _MASK_ROWS[name]]) for name in SHAPE_NAMES]
    + [np.zeros((MASK_SIZE, MASK_SIZE), bool)]
)

#: ``(9, 11)`` int32: row ``r`` of mask ``s`` as a word whose bit ``c`` is pixel (r, c).
MASK_BITS = (MASKS.astype(np.int32) << np.arange(MASK_SIZE, dtype=np.int32)).sum(-1)
MASK_BITS = MASK_BITS.astype(np.int32)

#: Colour of object ``i % 8`` (uint8 RGB).
COLORS = np.array(
    [
        (228, 26, 28),  # red
        (55, 126, 184),  # blue
        (77, 175, 74),  # green
        (152, 78, 163),  # purple
        (255, 127, 0),  # orange
        (255, 255, 51),  # yellow
        (166, 86, 40),  # brown
        (247, 129, 191),  # pink
    ],
    dtype=np.uint8,
)

#: Distribution-shift variants act on objects 0, 1, 2 only.
SHIFTED = 3
#: MultiShape: circle -> diamond, triangle -> pentagon, square -> scalene triangle.
ALT_SHAPES = np.array([5, 6, 7], np.int32)
#: MultiColor: red -> yellow, blue -> brown, green -> pink.
ALT_COLORS = COLORS[[5, 6, 7]]

#: (d_row, d_col) of the four directions: 0 down, 1 left, 2 up, 3 right.
DIRECTIONS = np.array([[1, 0], [0, -1], [-1, 0], [0, 1]], np.int32)

Rule = Literal["navigation", "pushing"]


def _uniform(bits: jax.Array) -> jax.Array:
    """float32 in [0, 1) from uint32 bits (their top 24 bits, exactly representable)."""
    return (bits >> 8).astype(jnp.float32) * (1.0 / (1 << 24))


def _bernoulli(bits: jax.Array, p) -> jax.Array:
    return _uniform(bits) < p


def _distinct_cells(bits: jax.Array, num_cells: int) -> jax.Array:
    """``len(bits)`` distinct cells drawn uniformly without replacement, in draw order.

    Draw k takes the j-th still-free cell, j uniform in [0, num_cells - k). That cell is the
    least fixed point of ``c = j + #{earlier draws <= c}``, reached from ``c = j`` in at most k
    iterations: a few comparisons instead of a sort, a scan or a scatter, all slow when
    vmapped. (j comes from 24 random bits: its bias is below 1e-5 on grids up to 100 cells.)
    """
    n = bits.shape[0]
    ranks = jnp.floor(_uniform(bits) * (num_cells - jnp.arange(n))).astype(jnp.int32)
    cells = []
    for k in range(n):
        cell = ranks[k]
        if cells:
            earlier = jnp.stack(cells)
            for _ in range(k):
                cell = ranks[k] + jnp.sum(earlier <= cell)
        cells.append(cell)
    return jnp.stack(cells).astype(jnp.int32)


@struct.dataclass
class Shapes2DParams:
    """Numbers that may differ between vmapped environments (all pytree leaves)."""

    max_steps: int = 100
    step_reward: float = -0.01
    collision_reward: float = -0.1
    goal_reward: float = 1.0
    #: Per object 0..2, per episode: probability of its MultiShape / MultiColor alternative.
    shape_swap_prob: float = 0.0
    color_swap_prob: float = 0.0


@struct.dataclass
class Shapes2DState:
    """One environment's state. ``n`` is the number of objects, the last one the goal."""

    positions: jax.Array  # int32 (n, 2), (row, col) of each object's cell
    active: jax.Array  # bool (n,), False once an object is removed
    shapes: jax.Array  # int32 (n,), mask index of each object this episode
    colors: jax.Array  # uint8 (n, 3), colour of each object this episode
    step: jax.Array  # int32 (), steps taken in this episode
    episode_return: jax.Array  # float32 (), sum of rewards so far in this episode


class Shapes2D(Environment):
    """A Shapes2D task. ``rule`` picks Navigation or PushingNoAgent.

    Args:
        width: grid cells per side (the image is ``10 * width`` pixels square).
        num_objects: objects including the goal (the last one).
        rule: ``"navigation"`` or ``"pushing"`` (PushingNoAgent).
    """

    def __init__(self, width: int = 5, num_objects: int = 5, rule: Rule = "navigation",
                 name: str = "Shapes2D"):
        if rule not in ("navigation", "pushing"):
            raise ValueError(f"rule={rule!r} is not one of 'navigation', 'pushing'")
        if not isinstance(width, int | np.integer) or width < 2:
            raise ValueError(f"width={width!r} must be an integer of at least 2")
        min_objects = 3 if rule == "pushing" else 2
        if not isinstance(num_objects, int | np.integer) or not (
            min_objects <= num_objects <= width * width
        ):
            raise ValueError(
                f"num_objects={num_objects!r} must be an integer in [{min_objects}, "
                f"{width * width}] for a {width}x{width} {rule} grid"
            )
        self.width = int(width)
        self.num_objects = int(num_objects)
        self.rule = rule
        self.name = name

    # ------------------------------------------------------------------ spaces
    @property
    def default_params(self) -> Shapes2DParams:
        return Shapes2DParams()

    @property
    def num_movable(self) -> int:
        return self.num_objects - 1

    @property
    def num_actions(self) -> int:
        return 4 * self.num_movable

    @property
    def image_size(self) -> int:
        return CELL * self.width

    def action_space(self, params=None) -> Discrete:
        return Discrete(self.num_actions)

    def observation_space(self, params=None) -> Box:
        return Box(0, 255, (self.image_size, self.image_size, 3), jnp.uint8)

    # ------------------------------------------------------------------- reset
    def reset_state(self, key: jax.Array, params: Shapes2DParams) -> Shapes2DState:
        n, w = self.num_objects, self.width
        # One draw of random bits serves every choice: cheaper than a split and three draws,
        # and the reset runs at every vmapped step (auto-reset computes it unconditionally).
        m = min(SHIFTED, n)
        bits = jax.random.bits(key, (n + 2 * m,), jnp.uint32)
        cells = _distinct_cells(bits[:n], w * w)
        positions = jnp.stack([cells // w, cells % w], axis=-1).astype(jnp.int32)

        idx = np.arange(n)
        shapes = jnp.asarray(idx % 8, jnp.int32)
        colors = jnp.asarray(COLORS[idx % 8])
        swap_shape = _bernoulli(bits[n : n + m], params.shape_swap_prob)
        swap_color = _bernoulli(bits[n + m :], params.color_swap_prob)
        shapes = shapes.at[:m].set(jnp.where(swap_shape, ALT_SHAPES[:m], shapes[:m]))
        colors = colors.at[:m].set(
            jnp.where(swap_color[:, None], jnp.asarray(ALT_COLORS[:m]), colors[:m])
        )
        return Shapes2DState(
            positions=positions,
            active=jnp.ones((n,), bool),
            shapes=shapes,
            colors=colors,
            step=jnp.zeros((), jnp.int32),
            episode_return=jnp.zeros((), jnp.float32),
        )

    # -------------------------------------------------------------------- step
    def step_state(self, key: jax.Array, state: Shapes2DState, action, params: Shapes2DParams):
        """Apply one action (no auto-reset).

        Navigation: moving into the border or another movable object costs
        ``collision_reward`` and does not move; moving into the goal gives ``goal_reward`` and
        removes the moved object; the episode terminates when no movable object is left.

        PushingNoAgent: moving A into the goal or the border is a collision; moving A into a
        movable B pushes B one cell on (both move) if that cell is free; if that cell is the
        goal, B is removed (``goal_reward``) and A takes B's cell; if it holds another movable
        object or lies outside the grid, it is a collision. The episode terminates when one
        movable object is left.

        Every step adds ``step_reward``; an action on a removed object does nothing else.
        The episode is truncated after ``max_steps`` steps unless it terminated.
        """
        del key  # the dynamics are deterministic
        n, w, goal = self.num_objects, self.width, self.num_objects - 1
        action = jnp.asarray(action, jnp.int32)
        obj = action // 4
        valid = (action >= 0) & (action < self.num_actions)
        obj = jnp.clip(obj, 0, goal - 1)
        delta = jnp.asarray(DIRECTIONS)[action % 4]

        pos, active = state.positions, state.active
        movable = active & (jnp.arange(n) != goal)
        valid = valid & active[obj]

        def inside(p):
            return jnp.all((p >= 0) & (p < w))

        def occupant(p):
            """Whether an active movable object sits at ``p``, and which."""
            here = movable & jnp.all(pos == p, axis=-1)
            return jnp.any(here), jnp.argmax(here)

        def is_goal(p):
            return jnp.all(pos[goal] == p)

        src = pos[obj]
        tgt = src + delta
        tgt_in = inside(tgt)
        tgt_goal = tgt_in & is_goal(tgt)
        tgt_occ, other = occupant(tgt)
        tgt_occ = tgt_in & tgt_occ

        if self.rule == "navigation":
            reached = tgt_goal
            collision = ~tgt_in | (tgt_occ & ~tgt_goal)
            moves = tgt_in & ~tgt_goal & ~tgt_occ
            removed_obj = jnp.where(reached, obj, -1)
            new_pos = pos.at[obj].set(jnp.where(valid & moves, tgt, src))
        else:
            beyond = tgt + delta
            beyond_in = inside(beyond)
            beyond_goal = beyond_in & is_goal(beyond)
            beyond_occ = beyond_in & occupant(beyond)[0]
            free = tgt_in & ~tgt_goal & ~tgt_occ
            push = tgt_occ & beyond_in & ~beyond_goal & ~beyond_occ
            reached = tgt_occ & beyond_goal
            collision = ~(free | push | reached)
            removed_obj = jnp.where(reached, other, -1)
            a_moves = valid & (free | push | reached)
            b_moves = valid & push
            new_pos = pos.at[other].set(jnp.where(b_moves, beyond, pos[other]))
            new_pos = new_pos.at[obj].set(jnp.where(a_moves, tgt, src))

        reward = (
            params.step_reward
            + jnp.where(valid & collision, params.collision_reward, 0.0)
            + jnp.where(valid & reached, params.goal_reward, 0.0)
        ).astype(jnp.float32)
        new_active = active & ~(valid & (jnp.arange(n) == removed_obj))
        left = jnp.sum(new_active & (jnp.arange(n) != goal))
        terminated = left == 0 if self.rule == "navigation" else left <= 1
        step = state.step + 1
        truncated = (step >= params.max_steps) & ~terminated
        state = state.replace(
            positions=new_pos.astype(jnp.int32),
            active=new_active,
            step=step,
            episode_return=state.episode_return + reward,
        )
        return state, reward, terminated, truncated, {"is_success": terminated}

    # ------------------------------------------------------------ ground truth
    def object_id_mask(self, state: Shapes2DState, params=None) -> jax.Array:
        """``int32 (10w, 10w)``: 0 for background, ``i + 1`` where object ``i`` is visible."""
        return self._paint(state, jnp.arange(1, self.num_objects + 1, dtype=jnp.uint32)).astype(
            jnp.int32
        )

    def render(self, state: Shapes2DState, params=None) -> jax.Array:
        """``uint8 (10w, 10w, 3)`` image of ``state`` (also the observation).

        Under ``jax.vmap`` (the batch of environments, and seeds vmapped around it) on a CUDA
        GPU the whole batch is drawn by one Pallas kernel that writes whole 32-bit words of
        the image (``envs.shapes2d_pallas``, about twice XLA's rate there); elsewhere, or with
        ``envs.shapes2d.PALLAS_RENDER = False``, by :meth:`render_xla`. Both give the same
        bytes: ``tests/test_shapes2d_pallas.py`` runs the kernel in interpret mode, and
        ``tests/test_shapes2d_render.py`` compares the vmapped ``render`` (the kernel, on a GPU)
        with a naive painter.
        """
        del params
        fn = self.__dict__.get("_vmappable_render")
        if fn is None:
            fn = self.__dict__["_vmappable_render"] = _vmappable_render(self)
        return fn(state)

    def render_xla(self, state: Shapes2DState, params=None) -> jax.Array:
        """:meth:`render` in plain XLA for one environment (the CPU's and the fallback path)."""
        # One uint32 per pixel holding R, G, B in its low bytes (a reduction, so it is not
        # recomputed per pixel); the bitcast to bytes is free.
        image = self._paint(state, packed_colors(state))
        # A bitcast plus a 4->3 byte copy. Measured against shifting each channel out of the
        # word, against assembling 4 output bytes per 32-bit store and against three words per
        # four pixels, it was the fastest XLA form on the CPU and on an H100
        # (experiments/results/NOTES.md).
        return jax.lax.bitcast_convert_type(image, jnp.uint8)[..., :3]

    def _paint(self, state: Shapes2DState, values: jax.Array) -> jax.Array:
        """``uint32 (10w, 10w)``: ``values[i]`` where object ``i`` is visible, else 0.

        Objects are painted in index order, each over the ones before it, clipped at the
        border: the original renderer's procedure. Gathers and scatters are slow on the CPU, so
        this uses only elementwise integer work: every mask row is an 11-bit word, and pixel
        (y, x) of object i is bit ``x - 10 col_i`` of its row ``y - 10 row_i``, tested with an
        AND against a per-column one-bit word.
        """
        size = self.image_size
        pixels = jnp.arange(size, dtype=jnp.int32)
        dy = pixels[None, :] - CELL * state.positions[:, :1]  # (n, H)
        dx = pixels[None, :] - CELL * state.positions[:, 1:]  # (n, W)
        mask_rows = jnp.asarray(MASK_BITS, jnp.uint32)[state.shapes]  # (n, 11)
        offsets = jnp.arange(MASK_SIZE)
        # Row y of object i's mask as a word, and column x's one-bit word (0 outside the mask).
        # Written as reductions on purpose: XLA does not fuse a reduction into its consumer,
        # so these small arrays are computed once rather than again for every pixel.
        words = jnp.sum(jnp.where(dy[..., None] == offsets, mask_rows[:, None, :], 0), axis=-1)
        words = jnp.where(state.active[:, None], words, 0).astype(jnp.uint32)  # (n, H)
        column_bits = jnp.sum(
            jnp.where(dx[..., None] == offsets, jnp.left_shift(1, offsets), 0), axis=-1
        ).astype(jnp.uint32)  # (n, W)
        image = jnp.zeros((size, size), jnp.uint32)
        for i in range(self.num_objects):
            covered = (words[i][:, None] & column_bits[i][None, :]) != 0
            image = jnp.where(covered, values[i], image)
        return image

    def observation(self, state: Shapes2DState, params=None) -> jax.Array:
        return self.render(state, params)

    def object_features(self, state: Shapes2DState, params=None) -> jax.Array:
        """``float32 (n, 3 + n)`` ground-truth object vectors (the paper's ROCA:state input).

        Per object: row and column scaled to [0, 1], the in-play flag, and a one-hot identity.
        A removed object keeps its last position with the flag at 0.
        """
        n = self.num_objects
        scaled = state.positions.astype(jnp.float32) / (self.width - 1)
        return jnp.concatenate(
            [scaled, state.active[:, None].astype(jnp.float32), jnp.eye(n, dtype=jnp.float32)],
            axis=-1,
        )


def packed_colors(state: Shapes2DState) -> jax.Array:
    """uint32 ``(..., n)``: each object's colour as ``0x00BBGGRR`` (red in the lowest byte)."""
    shift = jnp.array([0, 8, 16], jnp.uint32)
    return jnp.sum(state.colors.astype(jnp.uint32) << shift, axis=-1, dtype=jnp.uint32)


def _use_pallas(env: Shapes2D, num_envs: int) -> bool:
    """Whether a batch of ``num_envs`` images goes through the Pallas kernel (decided when
    the program is traced, for the backend it is traced for)."""
    if not PALLAS_RENDER or jax.default_backend() != "gpu":
        return False
    if "nvidia" not in jax.devices()[0].device_kind.lower():
        return False  # a Triton kernel tried on NVIDIA cards only
    size = env.image_size
    return size * size % 4 == 0 and num_envs * 3 * (size * size // 4) < 2**31


def _vmappable_render(env: Shapes2D):
    """``env.render_xla`` for one state, whose ``jax.vmap`` renders the batch in one call:
    with the Pallas kernel where :func:`_use_pallas` allows, else ``vmap(render_xla)``.
    Nested vmaps (seeds x environments) are flattened into one batch."""
    from jax.custom_batching import custom_vmap

    def many(states):  # leading batch axis
        n = states.positions.shape[0]
        if _use_pallas(env, n):
            from envs.shapes2d_pallas import render_batch_pallas

            return render_batch_pallas(env, states, mode="words")
        return jax.vmap(lambda state: env.render_xla(state))(states)

    many = custom_vmap(many)

    @many.def_vmap
    def _many_rule(axis_size, in_batched, states):
        states = _broadcast_unbatched(states, in_batched[0], axis_size)
        # Outer axis first, then the inner batch: fold both into one.
        flat = jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), states)
        out = many(flat)
        return out.reshape(axis_size, -1, *out.shape[1:]), True

    one = custom_vmap(lambda state: env.render_xla(state))

    @one.def_vmap
    def _one_rule(axis_size, in_batched, state):
        return many(_broadcast_unbatched(state, in_batched[0], axis_size)), True

    return one


def _broadcast_unbatched(tree, batched, size: int):
    """Give every leaf of ``tree`` that ``batched`` marks False a leading axis of ``size``."""
    return jax.tree.map(lambda x, b: x if b else jnp.broadcast_to(x, (size, *x.shape)),
                        tree, batched)
