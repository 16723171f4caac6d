"""Where a Shapes2D step spends its time: each part alone inside a jitted ``lax.scan``.

    python -m experiments.profile_envs [--sizes 16384 262144] [--steps 50]

Parts: random keys and actions, ``step_state``, ``reset_state``, ``render`` (and variants,
among them the Pallas kernel of ``envs.shapes2d_pallas``, GPU only), and the whole
auto-reset ``step``. Each scan carries its outputs, so XLA
cannot drop the work. Prints environments per second for each part.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

import envs
from envs.shapes2d import packed_colors
from experiments.common import time_call, write_result


def profile_size(env, params, n: int, T: int) -> list[dict]:
    results = []
    keys = jax.random.split(jax.random.key(0), n)
    _, st0 = jax.vmap(env.reset_env, in_axes=(0, None))(keys, params)
    nact = env.num_actions

    def scan(body, init):
        return jax.jit(lambda c: jax.lax.scan(lambda c, _: (body(c), None), c, None, T)[0])

    def rng(c):
        key, acc = c
        key, ka, ks = jax.random.split(key, 3)
        a = jax.random.randint(ka, (n,), 0, nact)
        k = jax.random.split(ks, n)
        return key, acc + a + jax.random.key_data(k)[:, 0].astype(jnp.int32)

    def step_state(st):
        a = (jnp.arange(n) + st.step) % nact
        return jax.vmap(lambda s, a: env.step_state(keys[0], s, a, params)[0])(st, a)

    def reset_state(c):
        st, k = c
        k, sub = jax.random.split(k)
        return jax.vmap(lambda k: env.reset_state(k, params))(jax.random.split(sub, n)), k

    def render(c):
        st, _ = c
        st = st.replace(positions=(st.positions + 1) % env.width)
        return st, jax.vmap(lambda s: env.render(s, params))(st)

    def packed_image(s):
        return env._paint(s, packed_colors(s))

    def render_variant(finish):
        def body(c):
            st, _ = c
            st = st.replace(positions=(st.positions + 1) % env.width)
            return st, jax.vmap(lambda s: finish(packed_image(s)))(st)
        return body

    # The byte conversion of the image fused with the painting (what env.render compiles to)
    # against an image first written as uint32 words (optimization_barrier stops the fusion),
    # and the words alone (the painting's own cost).
    barrier = render_variant(lambda img: jax.lax.bitcast_convert_type(
        jax.lax.optimization_barrier(img), jnp.uint8)[..., :3])
    words_only = render_variant(lambda img: img)

    # Three output words per four pixels, assembled with shifts (2500 = 4 x 625 pixels,
    # 7500 bytes = 3 x 625 words), then a bitcast to bytes; and the same words left as uint32.
    def grouped_words(img):
        p0, p1, p2, p3 = (img.reshape(-1, 4)[:, k] for k in range(4))
        return jnp.stack([p0 | (p1 << 24), (p1 >> 8) | (p2 << 16), (p2 >> 16) | (p3 << 8)], -1)

    size = env.image_size
    grouped = render_variant(lambda img: jax.lax.bitcast_convert_type(
        grouped_words(img), jnp.uint8).reshape(size, size, 3))
    grouped_u32 = render_variant(grouped_words)

    # The Pallas (Triton) kernel that writes the output words directly (envs/shapes2d_pallas.py):
    # "groups" evaluates each pixel once (four pixels -> three words, stride-3 stores),
    # "words" one word per element (two pixels each, unit-stride stores).
    def pallas_render(mode):
        def body(c):
            # Imported here, inside the timed part's try: an import error is reported too.
            from envs.shapes2d_pallas import render_batch_pallas

            st, _ = c
            st = st.replace(positions=(st.positions + 1) % env.width)
            return st, render_batch_pallas(env, st, params, mode=mode)
        return body

    def full_step(c):
        st, obs, k = c
        k, ka, ks = jax.random.split(k, 3)
        a = jax.random.randint(ka, (n,), 0, nact)
        obs, st, *_ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(ks, n), st, a, params)
        return st, obs, k

    img0 = jnp.zeros((n, env.image_size, env.image_size, 3), jnp.uint8)
    parts = {
        "rng (keys+actions)": (rng, (jax.random.key(1), jnp.zeros((n,), jnp.int32))),
        "step_state": (step_state, st0),
        "reset_state": (reset_state, (st0, jax.random.key(2))),
        "render": (render, (st0, img0)),
        "render barrier": (barrier, (st0, img0)),
        "render grouped words": (grouped, (st0, img0)),
        "render grouped, uint32 out": (grouped_u32, (st0, jnp.zeros(
            (n, env.image_size**2 // 4, 3), jnp.uint32))),
        "render uint32 words only": (words_only,
                                     (st0, jnp.zeros((n, env.image_size, env.image_size),
                                                     jnp.uint32))),
        "render pallas": (pallas_render("groups"), (st0, img0)),
        "render pallas words": (pallas_render("words"), (st0, img0)),
        "step (auto-reset, render)": (full_step, (st0, img0, jax.random.key(3))),
    }
    for name, (body, init) in parts.items():
        if name.startswith("render pallas"):
            # A Triton kernel: no CPU lowering (interpret mode would time the interpreter), and
            # a lowering or compile failure on the GPU must not end the profile.
            if jax.default_backend() == "cpu":
                print(f"{n:>8} {name:28s} skipped on the CPU (Triton kernel)", flush=True)
                continue
            try:
                _, seconds = time_call(scan(body, init), init, repeats=3)
            except Exception as err:  # noqa: BLE001  (report any failure and go on)
                print(f"{n:>8} {name:28s} failed: {type(err).__name__}: {err}", flush=True)
                continue
        else:
            _, seconds = time_call(scan(body, init), init, repeats=3)
        rate = n * T / seconds
        results.append({"num_envs": n, "part": name, "envs_per_s": rate})
        print(f"{n:>8} {name:28s} {rate:>16,.0f} env-steps/s", flush=True)
    return results


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="Navigation5x5")
    parser.add_argument("--sizes", type=int, nargs="+", default=[16384, 262144])
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    env, params = envs.make(args.task)
    T = args.steps
    results = []
    for n in args.sizes:
        results += profile_size(env, params, n, T)
    write_result({"device": jax.devices()[0].device_kind, "results": results}, args.out)


if __name__ == "__main__":
    main()
