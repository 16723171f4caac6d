"""Closed-form ray casting against planes, boxes and capsules in jax.numpy.

A primary-ray renderer for small scenes seen from a fixed camera. Vectors are triples
``(x, y, z)`` of arrays (or Python floats) rather than arrays with a trailing axis of 3:
per-ray work then stays elementwise on ``(rays,)`` arrays, which XLA fuses into a few
loops, instead of small reductions and ``(rays, 3)`` intermediates whose producers it
recomputes per component. The camera origin is a triple of Python floats, so every term
that depends only on it and on a shape's pose is a per-world scalar.

Distance functions return, per ray, the distance ``t`` along the unit direction to the first
hit in front of the origin, or ``MISS``. Normal functions take the hit points and return the
outward unit normal there. Rays are assumed to start outside every solid (a camera above a
table). Everything runs under ``jit``, ``vmap`` and ``lax.scan``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

#: Distance reported for a ray that hits nothing (finite, so arithmetic on it stays finite).
MISS = 1e6


def dot(a, b):
    """Dot product of two triples."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def columns(rotation):
    """The three columns of a ``(3, 3)`` rotation, each a triple of scalars."""
    return [tuple(rotation[i, k] for i in range(3)) for k in range(3)]


def camera_rays(rotation, fovy_deg: float, height: int, width: int, samples: int = 1):
    """Unit ray directions through a pinhole camera's pixels, as MuJoCo's cameras define them.

    Args:
        rotation: ``(3, 3)`` camera frame in world coordinates, columns = image right, image
            up and the backward viewing axis (MuJoCo's ``cam_xmat``: the camera looks along
            ``-rotation[:, 2]``).
        fovy_deg: vertical field of view in degrees.
        height, width: image size in pixels.
        samples: ``samples x samples`` rays per pixel on a regular sub-pixel grid (1: the
            pixel centre).

    Returns:
        ``float32 (height * samples, width * samples, 3)``: row 0 is the top of the image;
        sub-pixel ``(a, b)`` of pixel ``(i, j)`` is row ``i * samples + a``, column
        ``j * samples + b``.
    """
    rotation = np.asarray(rotation, np.float64)
    right, up, back = rotation[:, 0], rotation[:, 1], rotation[:, 2]
    rows, cols = height * samples, width * samples
    tan_half = np.tan(np.deg2rad(fovy_deg) / 2)
    v = 1.0 - 2.0 * (np.arange(rows) + 0.5) / rows  # +1 at the top edge
    u = 2.0 * (np.arange(cols) + 0.5) / cols - 1.0  # -1 at the left edge
    dirs = (
        -back[None, None, :]
        + tan_half * v[:, None, None] * up[None, None, :]
        + tan_half * (width / height) * u[None, :, None] * right[None, None, :]
    )
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    return dirs.astype(np.float32)


def _safe_inverse(x):
    return 1.0 / jnp.where(jnp.abs(x) < 1e-12, 1e-12, x)


def plane_z_distance(o, d, height: float = 0.0):
    """Rays against the plane ``z = height``, hit from above."""
    down = d[2] < 0
    t = (height - o[2]) / jnp.where(down, d[2], -1.0)
    return jnp.where(down & (t > 0), t, MISS)


def slab_distance(o, inv_d, lo, hi):
    """Rays against the axis-aligned box ``lo <= x <= hi`` (triples); ``inv_d = 1 / d``."""
    t_near, t_far = None, None
    for k in range(3):
        t1 = (lo[k] - o[k]) * inv_d[k]
        t2 = (hi[k] - o[k]) * inv_d[k]
        near, far = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
        t_near = near if t_near is None else jnp.maximum(t_near, near)
        t_far = far if t_far is None else jnp.minimum(t_far, far)
    return jnp.where((t_far >= t_near) & (t_near > 0), t_near, MISS)


def aabb_distance(o, inv_d, center, half):
    """Rays against an axis-aligned box of ``center`` (triple) and scalar ``half`` extent."""
    lo = tuple(c - half for c in center)
    hi = tuple(c + half for c in center)
    return slab_distance(o, inv_d, lo, hi)


def box_distance(o, d, center, rotation, half):
    """Rays against an oriented box: ``rotation`` ``(3, 3)`` (columns = box axes), ``half``
    the three half extents along them."""
    axes = columns(rotation)
    rel = sub(o, center)
    o_local = tuple(dot(rel, axis) for axis in axes)
    d_local = tuple(dot(d, axis) for axis in axes)
    inv = tuple(_safe_inverse(x) for x in d_local)
    return slab_distance(o_local, inv, tuple(-h for h in half), tuple(half))


def capsule_distance(o, d, a, b, radius):
    """Rays against a capsule, the segment ``a``-``b`` swept by a ball of ``radius``.

    The first hit on the cylinder's side if it lies between the end caps, else the first hit
    on the cap sphere on that side. A ray that misses the infinite cylinder misses both caps,
    which lie inside it.
    """
    ba = sub(b, a)
    oa = sub(o, a)
    baba = dot(ba, ba)
    baoa = dot(ba, oa)
    bard = dot(ba, d)
    qa = baba - bard * bard
    qb = baba * dot(d, oa) - baoa * bard
    qc = baba * dot(oa, oa) - baoa * baoa - radius * radius * baba
    disc = qb * qb - qa * qc
    meets_cylinder = (disc >= 0) & (qa > 1e-12)
    t_side = (-qb - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.where(qa > 1e-12, qa, 1.0)
    y = baoa + t_side * bard  # where the side hit lies along the axis, times |ba|
    on_side = meets_cylinder & (y > 0) & (y < baba)
    first_cap = y <= 0
    ob = sub(o, b)
    oc = tuple(jnp.where(first_cap, oa[k], ob[k]) for k in range(3))
    cc = jnp.where(first_cap, dot(oa, oa), dot(ob, ob)) - radius * radius
    cb = dot(d, oc)
    cap_disc = cb * cb - cc
    t_cap = -cb - jnp.sqrt(jnp.maximum(cap_disc, 0.0))
    on_cap = meets_cylinder & ~on_side & (cap_disc > 0)
    t = jnp.where(on_side, t_side, jnp.where(on_cap, t_cap, MISS))
    return jnp.where(t > 0, t, MISS)


def _face_normal(rel, half):
    """Unit normal of the box face nearest to the local point ``rel`` (box frame)."""
    q = tuple(jnp.abs(rel[k]) / half[k] for k in range(3))
    is_x = (q[0] >= q[1]) & (q[0] >= q[2])
    is_y = ~is_x & (q[1] >= q[2])
    is_z = ~is_x & ~is_y
    return tuple(jnp.where(face, jnp.sign(rel[k]), 0.0)
                 for k, face in enumerate((is_x, is_y, is_z)))


def aabb_normal(p, center, half):
    """Normal at hit points ``p`` on an axis-aligned box (``half``: scalar)."""
    return _face_normal(sub(p, center), (half, half, half))


def box_normal(p, center, rotation, half):
    """Normal at hit points ``p`` on an oriented box."""
    axes = columns(rotation)
    rel = sub(p, center)
    n_local = _face_normal(tuple(dot(rel, axis) for axis in axes), half)
    return tuple(sum(n_local[j] * axes[j][k] for j in range(3)) for k in range(3))


def capsule_normal(p, a, b, radius):
    """Normal at hit points ``p`` on a capsule."""
    ba = sub(b, a)
    pa = sub(p, a)
    s = jnp.clip(dot(pa, ba) / dot(ba, ba), 0.0, 1.0)
    return tuple((pa[k] - s * ba[k]) / radius for k in range(3))
