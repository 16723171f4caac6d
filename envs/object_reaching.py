"""Object Reaching: a TriFinger reaches a target cube among three distractors (MuJoCo MJX).

The paper's 3D task (CausalWorld's TriFinger as wrapped by OCRL), rebuilt from the facts in
``shared/REFERENCE.md`` section 2:

* Robot: ``envs/assets/trifinger.xml``, capsules and boxes. Only ``finger_120`` moves (3 hinge
  joints); the other two fingers are welded at the raised pose ``(-1.57, 0.074, -3.0)``
  the original PD-holds them at.
* Action: 3 numbers in ``[-1, 1]``, mapped linearly to joint targets between
  ``ACTION_LOW = (-1.57, -1.2, -3.0)`` and ``ACTION_HIGH = (1.0, 1.57, 3.0)``. Each action
  runs ``frame_skip = 10`` physics steps of 4 ms (250 Hz physics, 25 Hz control) with the PD
  torque ``clip(kp (target - q) - kd qdot, +-0.36)``, kp 10, kd (0.1, 0.3, 0.001), followed,
  as in CausalWorld's ``TriFingerRobot``, by its safety damping ``clip(tau - safety_kd qdot,
  +-0.36)`` with ``safety_kd = (0.08, 0.08, 0.04)`` (set it to 0 for the bare PD law).
  Actions outside ``[-1, 1]`` are clipped, non-finite entries act as 0; an action of another
  shape is a ``ValueError`` at trace time. The gymnasium adapter rejects out-of-space actions.
* Cubes: four, side 0.055, centres at z = 0.0325, visual only (the finger passes through
  them). Placement: CausalWorld's ``Stage.random_position`` -- angle uniform in
  ``(-3.14, 0.785)`` and radius ``0.15 sqrt(U)``, i.e. uniform over the area of that sector
  of the disc -- cube by cube, each redrawn until its centre is more than 0.065 from every
  earlier cube's along x or along y. Here each cube draws ``placement_draws`` candidates at
  once and takes the first that fits (the same distribution as redrawing); if none fits
  (probability below 1e-8 per episode at the default 128), it takes the candidate farthest
  from the others in that sense.
* One cube, uniformly at random, is the target. Colours (VOYC by default): the target's, and
  for each distractor one of ``distractor_colors`` drawn independently (repeats allowed), so
  unseen distractor colours are a params change.
* A cube is touched when ``mean(|fingertip - centre|) < 0.021`` over x, y, z, checked after
  each action. Touching the target: reward ``success_reward`` (1), terminated, success.
  Touching only distractors: reward 0, terminated, failure (``info["touched_distractor"]``).
  (The touch regions of two cubes can overlap; a step that touches both counts as a success,
  as in the original, whose reward looks only at the target.) Truncated at ``max_steps`` (100).
* Observation: the ``uint8 (64, 64, 3)`` image of the task camera (distance 0.6, yaw 0, pitch
  -60 deg, vertical field of view 60 deg), rendered in pure JAX by closed-form ray casting
  (``envs.raycast``): ``supersample x supersample`` rays per pixel averaged (the original
  renders larger and resizes to 64x64), ambient + diffuse light, no shadows.
  :meth:`object_id_mask` gives the per-pixel object id at pixel centres (0 table, 1 robot,
  2..5 cubes), :meth:`depth_image` the distance to the first surface there, and
  :meth:`object_features` the ground-truth object vectors.

Physics is MJX's ``mjx.step`` (semi-implicit Euler, 4 ms; the stiffest mode, joint 2 with
about 6e-4 kg m^2 under kp 10, has omega dt ~ 0.5, well inside Euler's stability limit of 2,
so ``implicitfast`` would buy nothing) with contacts and constraints disabled: the cubes are
visual only and the finger cannot reach the table (see the MJCF's header). Finger-to-finger
contacts are not modelled either (the original pybullet robot has self-collision, with the
raised fingers PD-held, not welded): finger_120 can pass through the raised fingers, as in
about 11 % of the states a uniformly random policy visits; the scripted controller's path
avoids them. MJX runs on :func:`load_physics_model`, the asset without the parts that never
move. The state carries only the moving finger's ``qpos``/``qvel``; each physics step rebuilds
the MJX data from a template, which is exact here because no solver warm start or contact
state exists to carry. Kinematics for rendering, touches and the scripted controller is a
closed-form forward kinematics read off the same model (tested against MuJoCo).
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import io
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from envs import raycast
from envs.environment import Environment
from envs.spaces import Box


def _import_mjx():
    """``mujoco.mjx``, without the two lines it prints when the optional Warp backend is
    not installed ("Failed to import warp: ..."): this environment runs MJX's JAX backend,
    and the notice reads like an error to someone starting a run. Other output passes."""
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        module = importlib.import_module("mujoco.mjx")
    for line in printed.getvalue().splitlines():
        if not line.startswith(("Failed to import warp:", "Failed to import mujoco_warp:")):
            print(line)
    return module


mjx = _import_mjx()

ASSET = Path(__file__).resolve().parent / "assets" / "trifinger.xml"

NUM_CUBES = 4
CUBE_HALF = 0.0275
ACTION_LOW = np.array([-1.57, -1.2, -3.0], np.float32)
ACTION_HIGH = np.array([1.0, 1.57, 3.0], np.float32)
#: The raised pose every finger starts in; finger_0 and finger_240 stay there.
RAISED_QPOS = np.array([-1.57, 0.074, -3.0], np.float32)

#: Target colour, then the three distractor colours (RGB in [0, 1]).
VOYC = (
    (0.933, 0.51, 0.933),  # violet target
    ((1.0, 0.647, 0.0), (1.0, 1.0, 0.0), (0.0, 1.0, 1.0)),  # orange, yellow, cyan
)
BGYR = (
    (0.0, 0.0, 1.0),  # blue target
    ((0.0, 0.502, 0.0), (1.0, 1.0, 0.0), (1.0, 0.0, 0.0)),  # green, yellow, red
)
COLOR_SCHEMES = {"VOYC": VOYC, "BGYR": BGYR}

#: Object ids in :meth:`ObjectReaching.object_id_mask`.
TABLE_ID, ROBOT_ID, FIRST_CUBE_ID = 0, 1, 2

#: Light: direction towards the light (from above, slightly from the camera's side) and
#: ambient share. Faces pointing straight up (table, cube tops) show their exact colour.
LIGHT_DIR = np.array([0.3, -0.4, 1.0]) / np.linalg.norm([0.3, -0.4, 1.0])
AMBIENT = 0.4

#: Scales of :meth:`ObjectReaching.object_features`: positions / 0.15 m (the arena radius),
#: joint positions / pi, joint velocities / 10 rad/s.
POSITION_SCALE, QPOS_SCALE, QVEL_SCALE = 0.15, np.pi, 10.0

FINGER_BODIES = ("upper_link_120", "middle_link_120", "lower_link_120")
TIP_SITE = "tip_120"


def _array(values) -> jax.Array:
    return jnp.asarray(np.asarray(values, np.float32))


def _field(values):
    return struct.field(pytree_node=True, default_factory=lambda: _array(values))


@struct.dataclass
class ObjectReachingParams:
    """Numbers that may differ between vmapped environments (all pytree leaves)."""

    max_steps: int = 100
    success_reward: float = 1.0
    touch_threshold: float = 0.021
    #: ``(3,)`` target colour and ``(k, 3)`` distractor palette, RGB in [0, 1].
    target_color: jax.Array = _field(VOYC[0])
    distractor_colors: jax.Array = _field(VOYC[1])
    kp: jax.Array = _field([10.0, 10.0, 10.0])
    kd: jax.Array = _field([0.1, 0.3, 0.001])
    safety_kd: jax.Array = _field([0.08, 0.08, 0.04])
    max_torque: float = 0.36
    initial_qpos: jax.Array = _field(RAISED_QPOS)
    #: Cube placement: sector of the disc and the x/y separation rule.
    arena_radius: float = 0.15
    angle_low: float = -3.14
    angle_high: float = 0.785
    min_separation: float = 0.065
    cube_height: float = 0.0325


@struct.dataclass
class ObjectReachingState:
    """One environment's state."""

    qpos: jax.Array  # float32 (3,), finger_120's joint angles
    qvel: jax.Array  # float32 (3,), finger_120's joint velocities
    cube_pos: jax.Array  # float32 (4, 3), cube centres
    cube_colors: jax.Array  # float32 (4, 3), RGB in [0, 1]
    target: jax.Array  # int32 (), index of the target cube
    step: jax.Array  # int32 (), steps taken in this episode
    episode_return: jax.Array  # float32 (), sum of rewards so far in this episode


def _quat_to_mat(quat) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, np.float64))
    return mat.reshape(3, 3)


def _axis_angle(axis: np.ndarray, angle) -> jax.Array:
    """``(3, 3)`` rotation by ``angle`` about the unit ``axis`` (Rodrigues)."""
    k = jnp.asarray(
        [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]],
        jnp.float32,
    )
    return jnp.eye(3) + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * (k @ k)


@functools.lru_cache(maxsize=1)
def load_model() -> mujoco.MjModel:
    """The TriFinger MjModel of ``envs/assets/trifinger.xml`` (cached; treat as read-only)."""
    return mujoco.MjModel.from_xml_path(str(ASSET))


@functools.lru_cache(maxsize=1)
def load_physics_model() -> mujoco.MjModel:
    """What the physics needs of the model: finger_120's bodies, joints, inertias and motors.

    The welded fingers, the cubes, every geom, site and camera are removed (``MjSpec``), so
    MJX does no per-step kinematics for things that never move or never matter for the
    dynamics (inertias are explicit). Its ``mj_step`` equals the full model's.
    """
    spec = mujoco.MjSpec.from_file(str(ASSET))
    for name in ("finger_0", "finger_240", *(f"cube_{k}" for k in range(NUM_CUBES))):
        spec.delete(spec.body(name))
    for element in [*spec.geoms, *spec.sites, *spec.cameras]:
        spec.delete(element)
    return spec.compile()


@functools.lru_cache(maxsize=1)
def _mjx_physics():
    """The MJX physics model and a data template, shared by every environment instance."""
    model = mjx.put_model(load_physics_model())
    return model, mjx.make_data(model)


#: ``(image_size, supersample) ->`` static-geom hits per ray, shared by every instance.
_STATIC_HITS: dict[tuple[int, int], tuple] = {}


class _Scene:
    """Everything read off the MjModel once: the finger's kinematic chain, its geoms, the
    static geoms (table, welded fingers) and the camera. Plain numpy."""

    def __init__(self, model: mujoco.MjModel):
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        ids = [model.body(name).id for name in FINGER_BODIES]
        parent = int(model.body_parentid[ids[0]])
        self.base_pos = data.xpos[parent].copy()
        self.base_rot = data.xmat[parent].reshape(3, 3).copy()
        self.body_pos, self.body_rot, self.axes = [], [], []
        for body in ids:
            if model.body_jntnum[body] != 1:
                raise ValueError(f"body {model.body(body).name!r} must have one joint")
            joint = int(model.body_jntadr[body])
            if np.any(model.jnt_pos[joint] != 0):
                raise ValueError(f"joint {model.joint(joint).name!r} must sit at its body origin")
            self.body_pos.append(model.body_pos[body].copy())
            self.body_rot.append(_quat_to_mat(model.body_quat[body]))
            self.axes.append(model.jnt_axis[joint].copy())
        tip = model.site(TIP_SITE)
        self.tip_body = ids.index(int(tip.bodyid[0]))
        self.tip_pos = tip.pos.copy()

        def colour(g):
            mat = model.geom_matid[g]
            return (model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g])[:3].copy()

        cube_bodies = {model.body(f"cube_{k}").id for k in range(NUM_CUBES)}
        self.moving = []  # (type, body index in the chain, local pos, local rot, size, rgb)
        self.static = []  # (type, world pos, world rot, size, rgb, object id)
        for g in range(model.ngeom):
            body, gtype = int(model.geom_bodyid[g]), int(model.geom_type[g])
            if body in cube_bodies:
                continue
            if gtype not in (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_BOX,
                             mujoco.mjtGeom.mjGEOM_CAPSULE):
                raise ValueError(f"geom {model.geom(g).name!r}: only planes, boxes and "
                                 "capsules can be rendered")
            if body in ids:
                self.moving.append((gtype, ids.index(body), model.geom_pos[g].copy(),
                                    _quat_to_mat(model.geom_quat[g]), model.geom_size[g].copy(),
                                    colour(g)))
            else:
                rot = data.geom_xmat[g].reshape(3, 3)
                if gtype == mujoco.mjtGeom.mjGEOM_PLANE and not np.allclose(rot[:, 2], [0, 0, 1]):
                    raise ValueError(f"plane {model.geom(g).name!r} must be horizontal")
                ident = TABLE_ID if gtype == mujoco.mjtGeom.mjGEOM_PLANE else ROBOT_ID
                self.static.append((gtype, data.geom_xpos[g].copy(), rot.copy(),
                                    model.geom_size[g].copy(), colour(g), ident))
        cam = model.camera("overview").id
        self.cam_pos = data.cam_xpos[cam].copy()
        self.cam_rot = data.cam_xmat[cam].reshape(3, 3).copy()
        self.cam_fovy = float(model.cam_fovy[cam])


class ObjectReaching(Environment):
    """The Object Reaching task. See the module docstring for the rules.

    Args:
        image_size: side of the square observation in pixels (64 in the paper).
        supersample: rays per pixel along each axis, averaged (anti-aliasing). Cost grows
            with its square; 1 casts one ray through each pixel centre.
        frame_skip: physics steps per action (10: 25 Hz control at 250 Hz physics).
        placement_draws: candidate positions drawn per cube (see the module docstring).
        name: the task name reported by the registry.
    """

    render_fps = 25  # control rate: 250 Hz physics / frame_skip 10

    def __init__(self, image_size: int = 64, supersample: int = 2, frame_skip: int = 10,
                 placement_draws: int = 128, name: str = "ObjectReaching"):
        for arg, value, low in (("image_size", image_size, 8), ("supersample", supersample, 1),
                                ("frame_skip", frame_skip, 1),
                                ("placement_draws", placement_draws, 1)):
            if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < low:
                raise ValueError(f"{arg}={value!r} must be an integer of at least {low}")
        self.image_size = int(image_size)
        self.supersample = int(supersample)
        self.frame_skip = int(frame_skip)
        self.placement_draws = int(placement_draws)
        self.name = name
        self.model = load_model()
        self._scene = _Scene(self.model)
        self._mjx_model, self._data0 = _mjx_physics()
        size = self.image_size
        self._rays = raycast.camera_rays(self._scene.cam_rot, self._scene.cam_fovy, size, size,
                                         self.supersample).reshape(-1, 3)
        self._center_rays = raycast.camera_rays(self._scene.cam_rot, self._scene.cam_fovy,
                                                size, size, 1).reshape(-1, 3)
        self._origin = tuple(float(x) for x in self._scene.cam_pos)
        key = (self.image_size, self.supersample)
        if key not in _STATIC_HITS:
            _STATIC_HITS[key] = self._precompute_static(
                np.concatenate([self._rays, self._center_rays]))
        static = _STATIC_HITS[key]
        split = len(self._rays)
        self._static_hits = jax.tree.map(lambda x: x[:split], static)
        self._static_center_hits = jax.tree.map(lambda x: x[split:], static)
        self._render_rays = self._ray_bundle(self._rays)
        self._center_ray_bundle = self._ray_bundle(self._center_rays)

    # ------------------------------------------------------------------ spaces
    @property
    def default_params(self) -> ObjectReachingParams:
        return ObjectReachingParams()

    @property
    def camera(self) -> dict[str, np.ndarray | float]:
        """The camera: ``position (3,)``, ``rotation (3, 3)`` (columns right, up, backward)
        and ``fovy`` in degrees."""
        s = self._scene
        return {"position": s.cam_pos.copy(), "rotation": s.cam_rot.copy(), "fovy": s.cam_fovy}

    def pixel_rays(self) -> np.ndarray:
        """``float32 (image_size, image_size, 3)`` unit directions through the pixel centres
        (the rays of :meth:`object_id_mask`), all from ``camera["position"]``."""
        return self._center_rays.reshape(self.image_size, self.image_size, 3).copy()

    def action_space(self, params=None) -> Box:
        return Box(-1.0, 1.0, (3,), jnp.float32)

    def observation_space(self, params=None) -> Box:
        return Box(0, 255, (self.image_size, self.image_size, 3), jnp.uint8)

    # ----------------------------------------------------------------- actions
    @staticmethod
    def action_to_joint_target(action) -> jax.Array:
        """``float32 (..., 3)``: the joint targets of normalised actions (clipped to
        [-1, 1]; non-finite entries act as 0)."""
        action = jnp.asarray(action, jnp.float32)
        action = jnp.clip(jnp.where(jnp.isfinite(action), action, 0.0), -1.0, 1.0)
        return ACTION_LOW + (action + 1.0) * 0.5 * (ACTION_HIGH - ACTION_LOW)

    @staticmethod
    def joint_target_to_action(target) -> jax.Array:
        """The inverse of :meth:`action_to_joint_target` for targets inside the bounds."""
        target = jnp.asarray(target, jnp.float32)
        return jnp.clip(2.0 * (target - ACTION_LOW) / (ACTION_HIGH - ACTION_LOW) - 1.0, -1, 1)

    # -------------------------------------------------------------- kinematics
    def link_frames(self, qpos) -> list[tuple[jax.Array, jax.Array]]:
        """World ``(position (3,), rotation (3, 3))`` of the three moving links at ``qpos``."""
        s = self._scene
        pos = jnp.asarray(s.base_pos, jnp.float32)
        rot = jnp.asarray(s.base_rot, jnp.float32)
        frames = []
        for k in range(3):
            pos = pos + rot @ jnp.asarray(s.body_pos[k], jnp.float32)
            rot = rot @ jnp.asarray(s.body_rot[k], jnp.float32) @ _axis_angle(s.axes[k], qpos[k])
            frames.append((pos, rot))
        return frames

    def fingertip(self, qpos) -> jax.Array:
        """``float32 (3,)``: finger_120's fingertip (the site ``tip_120``) at ``qpos``."""
        pos, rot = self.link_frames(qpos)[self._scene.tip_body]
        return pos + rot @ jnp.asarray(self._scene.tip_pos, jnp.float32)

    def touch_distances(self, state: ObjectReachingState) -> jax.Array:
        """``float32 (4,)``: ``mean(|fingertip - cube centre|)`` per cube."""
        tip = self.fingertip(state.qpos)
        return jnp.mean(jnp.abs(tip - state.cube_pos), axis=-1)

    # ------------------------------------------------------------------- reset
    def reset_state(self, key: jax.Array, params: ObjectReachingParams) -> ObjectReachingState:
        k_pos, k_target, k_colour = jax.random.split(key, 3)
        target = jax.random.randint(k_target, (), 0, NUM_CUBES, dtype=jnp.int32)
        palette = jnp.asarray(params.distractor_colors, jnp.float32)
        choice = jax.random.randint(k_colour, (NUM_CUBES,), 0, palette.shape[0])
        is_target = (jnp.arange(NUM_CUBES) == target)[:, None]
        colours = jnp.where(is_target, jnp.asarray(params.target_color, jnp.float32),
                            palette[choice])
        xy = self._place_cubes(k_pos, params)
        height = jnp.full((NUM_CUBES, 1), params.cube_height, jnp.float32)
        return ObjectReachingState(
            qpos=jnp.asarray(params.initial_qpos, jnp.float32),
            qvel=jnp.zeros(3, jnp.float32),
            cube_pos=jnp.concatenate([xy, height], axis=-1),
            cube_colors=colours,
            target=target,
            step=jnp.zeros((), jnp.int32),
            episode_return=jnp.zeros((), jnp.float32),
        )

    def _place_cubes(self, key: jax.Array, params: ObjectReachingParams) -> jax.Array:
        """``float32 (4, 2)`` cube centres (x, y) by the rule in the module docstring."""
        m = self.placement_draws
        u = jax.random.uniform(key, (2, NUM_CUBES, m))
        angle = params.angle_low + u[0] * (params.angle_high - params.angle_low)
        radius = params.arena_radius * jnp.sqrt(u[1])
        candidates = jnp.stack([radius * jnp.cos(angle), radius * jnp.sin(angle)], axis=-1)
        chosen = [candidates[0, 0]]
        for k in range(1, NUM_CUBES):
            placed = jnp.stack(chosen)  # (k, 2)
            gap = jnp.max(jnp.abs(candidates[k][:, None, :] - placed[None]), axis=-1)  # (m, k)
            nearest = jnp.min(gap, axis=-1)
            fits = nearest > params.min_separation
            pick = jnp.where(jnp.any(fits), jnp.argmax(fits), jnp.argmax(nearest))
            chosen.append(candidates[k, pick])
        return jnp.stack(chosen)

    # -------------------------------------------------------------------- step
    def step_state(self, key: jax.Array, state: ObjectReachingState, action,
                   params: ObjectReachingParams):
        """Apply one action: ``frame_skip`` PD-controlled physics steps, then the touch rule.

        Returns ``(state, reward, terminated, truncated, info)`` with ``info["is_success"]``
        (the target was touched) and ``info["touched_distractor"]`` (only distractors were).
        """
        del key  # the dynamics are deterministic
        action = jnp.asarray(action)
        if action.shape != (3,):
            raise ValueError(f"action of shape {action.shape}: ObjectReaching expects shape "
                             "(3,), normalised joint targets in [-1, 1]")
        target_q = self.action_to_joint_target(action)
        qpos, qvel = self.simulate(state.qpos, state.qvel, target_q, params)
        state = state.replace(qpos=qpos, qvel=qvel)
        touched = self.touch_distances(state) < params.touch_threshold
        is_target = jnp.arange(NUM_CUBES) == state.target
        success = jnp.any(touched & is_target)
        distractor = jnp.any(touched & ~is_target) & ~success
        terminated = success | distractor
        reward = jnp.where(success, params.success_reward, 0.0).astype(jnp.float32)
        step = state.step + 1
        truncated = (step >= params.max_steps) & ~terminated
        state = state.replace(step=step, episode_return=state.episode_return + reward)
        return state, reward, terminated, truncated, {
            "is_success": success, "touched_distractor": distractor}

    def simulate(self, qpos, qvel, joint_target, params: ObjectReachingParams):
        """``frame_skip`` MJX steps under the PD law: ``(qpos, qvel)`` after them, each (3,)."""
        kp = jnp.asarray(params.kp, jnp.float32)
        kd = jnp.asarray(params.kd, jnp.float32)
        safety_kd = jnp.asarray(params.safety_kd, jnp.float32)
        limit = params.max_torque

        def physics_step(carry, _):
            q, qd = carry
            torque = jnp.clip(kp * (joint_target - q) - kd * qd, -limit, limit)
            torque = jnp.clip(torque - safety_kd * qd, -limit, limit)
            data = self._data0.replace(qpos=q, qvel=qd, ctrl=torque)
            data = mjx.step(self._mjx_model, data)
            return (data.qpos, data.qvel), None

        (qpos, qvel), _ = jax.lax.scan(physics_step, (qpos, qvel), None, self.frame_skip)
        return qpos.astype(jnp.float32), qvel.astype(jnp.float32)

    # --------------------------------------------------------------- rendering
    def _geom_primitive(self, gtype, pos, rot, size):
        """``(kind, shape parameters)`` of a MuJoCo geom at a world pose."""
        if gtype == mujoco.mjtGeom.mjGEOM_PLANE:
            return "plane", (pos[2],)
        if gtype == mujoco.mjtGeom.mjGEOM_BOX:
            return "box", (tuple(pos[k] for k in range(3)), rot, tuple(float(x) for x in size))
        axis = rot[:, 2] * float(size[1])  # capsule: size = (radius, half length) along z
        a = tuple(pos[k] - axis[k] for k in range(3))
        b = tuple(pos[k] + axis[k] for k in range(3))
        return "capsule", (a, b, float(size[0]))

    def _distance(self, rays, kind, shape):
        o, d = self._origin, rays["d"]
        if kind == "plane":
            return raycast.plane_z_distance(o, d, shape[0])
        if kind == "box":
            return raycast.box_distance(o, d, *shape)
        if kind == "capsule":
            return raycast.capsule_distance(o, d, *shape)
        return raycast.aabb_distance(o, rays["inv"], shape[0], CUBE_HALF)

    @staticmethod
    def _normal(p, kind, shape):
        if kind == "plane":
            zero = jnp.zeros_like(p[0])
            return zero, zero, zero + 1.0
        if kind == "box":
            return raycast.box_normal(p, *shape)
        if kind == "capsule":
            return raycast.capsule_normal(p, *shape)
        return raycast.aabb_normal(p, shape[0], CUBE_HALF)

    def _ray_bundle(self, rays: np.ndarray):
        d = tuple(jnp.asarray(rays[:, k]) for k in range(3))
        safe = np.where(np.abs(rays) < 1e-12, 1e-12, rays)
        return {"d": d, "inv": tuple(jnp.asarray(1.0 / safe[:, k]) for k in range(3))}

    def _precompute_static(self, rays: np.ndarray):
        """Per ray, the nearest hit among the geoms that never move:
        ``(t, normal (3 arrays), colour (3 arrays), id)``, numpy."""

        def cast(rays):
            bundle = {"d": tuple(rays[:, k] for k in range(3))}
            prims = []
            for gtype, pos, rot, size, rgb, ident in self._scene.static:
                prims.append((*self._geom_primitive(gtype, jnp.asarray(pos, jnp.float32),
                                                    jnp.asarray(rot, jnp.float32), size),
                              rgb, ident))
            t = jnp.full(rays.shape[:1], raycast.MISS, jnp.float32)
            best = jnp.full(rays.shape[:1], -1, jnp.int32)
            for g, (kind, shape, _, _) in enumerate(prims):
                t_g = self._distance(bundle, kind, shape)
                best = jnp.where(t_g < t, g, best)
                t = jnp.minimum(t, t_g)
            p = tuple(self._origin[k] + jnp.minimum(t, 10.0) * bundle["d"][k] for k in range(3))
            zero = jnp.zeros_like(t)
            normal, colour, ident = (zero, zero, zero), (zero, zero, zero), best * 0
            for g, (kind, shape, rgb, obj) in enumerate(prims):
                hit = best == g
                n_g = self._normal(p, kind, shape)
                normal = tuple(jnp.where(hit, n_g[k], normal[k]) for k in range(3))
                colour = tuple(jnp.where(hit, float(rgb[k]), colour[k]) for k in range(3))
                ident = jnp.where(hit, obj, ident)
            return t, normal, colour, ident

        # One compiled call: dispatching the ops one by one costs seconds.
        out = jax.jit(cast)(jnp.asarray(rays))
        return jax.tree.map(np.asarray, out)

    def _moving_primitives(self, qpos):
        """``[(kind, shape, rgb), ...]`` of finger_120's geoms at ``qpos``."""
        frames = self.link_frames(qpos)
        prims = []
        for gtype, link, lpos, lrot, size, rgb in self._scene.moving:
            pos, rot = frames[link]
            gpos = pos + rot @ jnp.asarray(lpos, jnp.float32)
            grot = rot @ jnp.asarray(lrot, jnp.float32)
            prims.append((*self._geom_primitive(gtype, gpos, grot, size), rgb))
        return prims

    def _trace(self, state: ObjectReachingState, rays, static):
        """Nearest hit per ray: ``(t, which)``, ``which`` 0 for a static geom, ``1 + g`` for
        moving geom g, ``1 + G + k`` for cube k; plus the moving primitives."""
        moving = self._moving_primitives(state.qpos)
        t = jnp.asarray(static[0])
        which = jnp.zeros(t.shape, jnp.int32)
        candidates = [(kind, shape) for kind, shape, _ in moving]
        candidates += [("cube", (tuple(state.cube_pos[k, j] for j in range(3)),))
                       for k in range(NUM_CUBES)]
        for g, (kind, shape) in enumerate(candidates, start=1):
            t_g = self._distance(rays, kind, shape)
            which = jnp.where(t_g < t, g, which)
            t = jnp.minimum(t, t_g)
        return t, which, moving

    def render(self, state: ObjectReachingState, params=None) -> jax.Array:
        """``uint8 (image_size, image_size, 3)``: the task camera's image of ``state``."""
        rays, static = self._render_rays, self._static_hits
        t, which, moving = self._trace(state, rays, static)
        d = rays["d"]
        p = tuple(self._origin[k] + jnp.minimum(t, 10.0) * d[k] for k in range(3))
        normal = tuple(jnp.asarray(x) for x in static[1])
        colour = tuple(jnp.asarray(x) for x in static[2])
        for g, (kind, shape, rgb) in enumerate(moving, start=1):
            hit = which == g
            n_g = self._normal(p, kind, shape)
            normal = tuple(jnp.where(hit, n_g[k], normal[k]) for k in range(3))
            colour = tuple(jnp.where(hit, float(rgb[k]), colour[k]) for k in range(3))
        # Cubes share one normal computation at the centre of whichever cube was hit.
        first = 1 + len(moving)
        centre = tuple(state.cube_pos[0, k] for k in range(3))
        cube_rgb = tuple(state.cube_colors[0, k] for k in range(3))
        for c in range(1, NUM_CUBES):
            hit = which == first + c
            centre = tuple(jnp.where(hit, state.cube_pos[c, k], centre[k]) for k in range(3))
            cube_rgb = tuple(jnp.where(hit, state.cube_colors[c, k], cube_rgb[k])
                             for k in range(3))
        on_cube = which >= first
        n_cube = raycast.aabb_normal(p, centre, CUBE_HALF)
        normal = tuple(jnp.where(on_cube, n_cube[k], normal[k]) for k in range(3))
        colour = tuple(jnp.where(on_cube, cube_rgb[k], colour[k]) for k in range(3))
        lambert = jnp.maximum(raycast.dot(normal, tuple(LIGHT_DIR)), 0.0) / float(LIGHT_DIR[2])
        shade = AMBIENT + (1.0 - AMBIENT) * lambert
        size, s = self.image_size, self.supersample
        channels = []
        for k in range(3):
            value = jnp.clip(colour[k] * shade, 0.0, 1.0).reshape(size, s, size, s)
            channels.append(value.mean(axis=(1, 3)) if s > 1 else value.reshape(size, size))
        return jnp.round(jnp.stack(channels, axis=-1) * 255.0).astype(jnp.uint8)

    def object_id_mask(self, state: ObjectReachingState, params=None) -> jax.Array:
        """``int32 (image_size, image_size)``: what the ray through each pixel centre hits
        first -- 0 table, 1 robot (any finger), ``2 + k`` cube k."""
        _, which, moving = self._trace(state, self._center_ray_bundle, self._static_center_hits)
        first = 1 + len(moving)
        ident = jnp.where(which == 0, jnp.asarray(self._static_center_hits[3]),
                          jnp.where(which < first, ROBOT_ID, FIRST_CUBE_ID + which - first))
        return ident.astype(jnp.int32).reshape(self.image_size, self.image_size)

    def depth_image(self, state: ObjectReachingState, params=None) -> jax.Array:
        """``float32 (image_size, image_size)``: distance from the camera along the ray
        through each pixel centre to the first surface."""
        t, _, _ = self._trace(state, self._center_ray_bundle, self._static_center_hits)
        return t.reshape(self.image_size, self.image_size)

    def observation(self, state: ObjectReachingState, params=None) -> jax.Array:
        return self.render(state, params)

    # ------------------------------------------------------------ ground truth
    def object_features(self, state: ObjectReachingState, params=None) -> jax.Array:
        """``float32 (5, 13)`` ground-truth object vectors (the paper's ROCA:state input).

        Row 0 is the robot, rows 1..4 the cubes in index order. Columns: position / 0.15 m
        (the fingertip for the robot, the centre for a cube), RGB colour (0 for the robot),
        an is-robot flag, and for the robot its joint positions / pi and joint velocities /
        10 rad/s (0 for cubes).
        """
        tip = self.fingertip(state.qpos)
        robot = jnp.concatenate([
            tip / POSITION_SCALE, jnp.zeros(3), jnp.ones(1),
            state.qpos / QPOS_SCALE, state.qvel / QVEL_SCALE,
        ])
        cubes = jnp.concatenate([
            state.cube_pos / POSITION_SCALE, state.cube_colors, jnp.zeros((NUM_CUBES, 7)),
        ], axis=-1)
        return jnp.concatenate([robot[None], cubes]).astype(jnp.float32)


def mj_ray_image(env: ObjectReaching, state: ObjectReachingState, model=None, data=None):
    """``(ids, distances)``, each ``(image_size, image_size)``: MuJoCo's own ray caster
    (``mujoco.mj_ray``) from the camera through every pixel centre of one state -- the
    reference the JAX renderer is tested against. ids: 0 table or nothing, 1 robot,
    2..5 cubes."""
    model = load_model() if model is None else model
    data = mujoco.MjData(model) if data is None else data
    data.qpos[:] = np.asarray(state.qpos)
    data.mocap_pos[:] = np.asarray(state.cube_pos)
    mujoco.mj_forward(model, data)
    cube_geom = {model.geom(f"cube_{k}").id: FIRST_CUBE_ID + k for k in range(4)}
    origin = env.camera["position"]
    geom = np.zeros(1, np.int32)
    ids, dist = [], []
    for ray in env.pixel_rays().reshape(-1, 3).astype(np.float64):
        dist.append(mujoco.mj_ray(model, data, origin, ray, None, 1, -1, geom))
        g = int(geom[0])
        if g < 0 or model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
            ids.append(TABLE_ID)
        else:
            ids.append(cube_geom.get(g, ROBOT_ID))
    shape = (env.image_size, env.image_size)
    return np.array(ids).reshape(shape), np.array(dist).reshape(shape)
