"""Task names -> (environment, params), and their gymnasium registration."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from envs.shapes2d import Shapes2D, Shapes2DParams

#: name -> (constructor keyword arguments, params keyword arguments).
_SHAPES2D_TASKS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "Navigation3x3": (dict(width=3, num_objects=2, rule="navigation"), {}),
    "Navigation5x5": (dict(width=5, num_objects=5, rule="navigation"), {}),
    "PushingNoAgent5x5": (dict(width=5, num_objects=5, rule="pushing"), {}),
    "Navigation10x10": (dict(width=10, num_objects=8, rule="navigation"), {}),
    "Navigation5x5MultiShape": (
        dict(width=5, num_objects=5, rule="navigation"),
        dict(shape_swap_prob=0.5),
    ),
    "Navigation5x5MultiColor": (
        dict(width=5, num_objects=5, rule="navigation"),
        dict(color_swap_prob=0.5),
    ),
}

_STATIC_OVERRIDES = ("width", "num_objects")


def _make_shapes2d(name: str, overrides: dict[str, Any]):
    ctor, params_kw = _SHAPES2D_TASKS[name]
    ctor, params_kw = dict(ctor), dict(params_kw)
    param_fields = [f.name for f in dataclasses.fields(Shapes2DParams)]
    allowed = list(_STATIC_OVERRIDES) + param_fields
    for key, value in overrides.items():
        if key in _STATIC_OVERRIDES:
            ctor[key] = value
        elif key in param_fields:
            params_kw[key] = value
        else:
            raise ValueError(
                f"unknown override {key!r} for task {name!r}; allowed: {', '.join(allowed)}"
            )
    if "max_steps" in params_kw and (
        not isinstance(params_kw["max_steps"], int) or params_kw["max_steps"] < 1
    ):
        raise ValueError(f"max_steps={params_kw['max_steps']!r} must be a positive integer")
    for prob in ("shape_swap_prob", "color_swap_prob"):
        if prob in params_kw and not 0.0 <= params_kw[prob] <= 1.0:
            raise ValueError(f"{prob}={params_kw[prob]!r} must lie in [0, 1]")
    return Shapes2D(name=name, **ctor), Shapes2DParams(**params_kw)


#: name -> colour scheme (``envs.object_reaching.COLOR_SCHEMES``).
_OBJECT_REACHING_TASKS = {"ObjectReaching": "VOYC", "ObjectReachingBGYR": "BGYR"}
_REACHING_STATIC = ("image_size", "supersample", "frame_skip", "placement_draws")


def _check_array(key, value, shape, low=None, high=None):
    """``value`` as float32 of ``shape`` (``None`` in ``shape``: any positive length)."""
    import numpy as np

    array = np.asarray(value, np.float32)
    ok = array.ndim == len(shape) and all(
        (n is None and m > 0) or n == m for n, m in zip(shape, array.shape, strict=True)
    ) and np.isfinite(array).all()
    if ok and low is not None:
        ok = bool((array >= low).all())
    if ok and high is not None:
        ok = bool((array <= high).all())
    if not ok:
        dims = ", ".join("k" if n is None else str(n) for n in shape)
        bounds = f" with values in [{low}, {high}]" if low is not None or high is not None else ""
        raise ValueError(f"{key}={value!r} must be a finite array of shape ({dims}){bounds}")
    return array


def _make_object_reaching(name: str, overrides: dict[str, Any]):
    # Imported here so that ``import envs`` does not load MuJoCo for the Shapes2D tasks.
    import jax.numpy as jnp
    import numpy as np

    from envs.object_reaching import COLOR_SCHEMES, ObjectReaching, ObjectReachingParams

    ctor: dict[str, Any] = {}
    scheme = _OBJECT_REACHING_TASKS[name]
    params_kw: dict[str, Any] = {}
    param_fields = [f.name for f in dataclasses.fields(ObjectReachingParams)]
    allowed = list(_REACHING_STATIC) + ["color_scheme"] + param_fields
    for key, value in overrides.items():
        if key in _REACHING_STATIC:
            ctor[key] = value
        elif key == "color_scheme":
            if value not in COLOR_SCHEMES:
                raise ValueError(f"color_scheme={value!r} is not one of "
                                 f"{', '.join(map(repr, COLOR_SCHEMES))}")
            scheme = value
        elif key in param_fields:
            params_kw[key] = value
        else:
            raise ValueError(
                f"unknown override {key!r} for task {name!r}; allowed: {', '.join(allowed)}"
            )
    target, distractors = COLOR_SCHEMES[scheme]
    params_kw.setdefault("target_color", target)
    params_kw.setdefault("distractor_colors", distractors)
    if "max_steps" in params_kw and (
        not isinstance(params_kw["max_steps"], int) or params_kw["max_steps"] < 1
    ):
        raise ValueError(f"max_steps={params_kw['max_steps']!r} must be a positive integer")
    arrays = {"target_color": ((3,), 0.0, 1.0), "distractor_colors": ((None, 3), 0.0, 1.0),
              "kp": ((3,), 0.0, None), "kd": ((3,), 0.0, None), "safety_kd": ((3,), 0.0, None),
              "initial_qpos": ((3,), None, None)}
    for key, (shape, low, high) in arrays.items():
        if key in params_kw:
            params_kw[key] = jnp.asarray(_check_array(key, params_kw[key], shape, low, high))
    positive = ("touch_threshold", "max_torque", "arena_radius", "cube_height")
    for key in positive:
        if key in params_kw and not (np.isfinite(params_kw[key]) and params_kw[key] > 0):
            raise ValueError(f"{key}={params_kw[key]!r} must be a positive number")
    if "min_separation" in params_kw and not params_kw["min_separation"] >= 0:
        raise ValueError(f"min_separation={params_kw['min_separation']!r} must be at least 0")
    low = params_kw.get("angle_low", ObjectReachingParams.angle_low)
    high = params_kw.get("angle_high", ObjectReachingParams.angle_high)
    if not low < high:
        raise ValueError(f"angle_low={low!r} must be below angle_high={high!r}")
    return ObjectReaching(name=name, **ctor), ObjectReachingParams(**params_kw)


_BUILDERS: dict[str, Callable[[str, dict[str, Any]], tuple[Any, Any]]] = {
    **{name: _make_shapes2d for name in _SHAPES2D_TASKS},
    **{name: _make_object_reaching for name in _OBJECT_REACHING_TASKS},
}


def registered_names() -> list[str]:
    """Every task name ``make`` accepts."""
    return list(_BUILDERS)


def _normalise(name: str) -> str:
    return name.lower().replace("_", "").replace("-", "")


def resolve_name(name: str) -> str:
    """The registered task name for ``name``, ignoring case, ``_`` and ``-``:
    ``navigation5x5`` -> ``Navigation5x5``, ``object_reaching`` -> ``ObjectReaching``."""
    if name in _BUILDERS:
        return name
    matches = [known for known in _BUILDERS if _normalise(known) == _normalise(name)]
    if len(matches) != 1:
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(registered_names())}")
    return matches[0]


def make(name: str, **overrides):
    """Build a task: ``env, params = envs.make("Navigation5x5", max_steps=50)``.

    Shapes2D overrides: ``width``, ``num_objects`` (fix array shapes) and any
    :class:`~envs.shapes2d.Shapes2DParams` field (``max_steps``, rewards, swap probabilities).

    Object Reaching overrides: ``image_size``, ``supersample``, ``frame_skip``,
    ``placement_draws`` (fix shapes and loop lengths), ``color_scheme`` (``"VOYC"`` or
    ``"BGYR"``) and any :class:`~envs.object_reaching.ObjectReachingParams` field, e.g.
    ``distractor_colors=[[...], ...]`` for unseen distractor colours.
    """
    if name not in _BUILDERS:
        raise ValueError(f"unknown task {name!r}; known tasks: {', '.join(registered_names())}")
    return _BUILDERS[name](name, overrides)


def register_gymnasium() -> None:
    """Register every task as ``roca/<Name>-v0`` (idempotent)."""
    import gymnasium

    for name in registered_names():
        env_id = f"roca/{name}-v0"
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point="envs.gym_adapter:GymEnv",
            vector_entry_point="envs.gym_adapter:GymVectorEnv",
            kwargs={"task": name},
        )
