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


_BUILDERS: dict[str, Callable[[str, dict[str, Any]], tuple[Any, Any]]] = {
    name: _make_shapes2d for name in _SHAPES2D_TASKS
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
