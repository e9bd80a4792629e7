"""MPE ``simple_tag`` across mpe2 releases, and its observation options.

mpe2 1.1 ships ``simple_tag_v3``; mpe2 1.2 replaced it by ``simple_tag_v4``. With the
settings in :data:`REFERENCE_V4_KWARGS`, v4 is the v3 world of the reference study: the same
observation layout (predator 16-D, prey 14-D), dynamics, rewards, action mapping and episode
end. ``tests/test_mpe2_versions.py`` replays a rollout recorded on mpe2 1.1 on the installed
release and compares every observation, reward and end flag. What v4 changed:

* ``curriculum`` (new, off): slows the prey in early stages;
* ``terminate_on_success`` (new, off): ends an episode once every prey is caught; with it on,
  success on the last cycle is a termination, where v3 gave the time limit precedence;
* ``radius`` and ``knn_mode`` (new) join v3's ``num_agent_neighbors`` /
  ``num_landmark_neighbors`` (partial observability, see :func:`simple_tag_obs_dims`);
* ``dynamic_rescaling`` only changes how the world is drawn.

Partial observability (all ``None`` by default, the reference's full observation):

* ``num_landmark_neighbors``: each agent sees only its k nearest obstacles;
* ``num_agent_neighbors``: each agent sees only its k nearest other agents;
* ``radius``: entities farther than this are hidden;
* ``knn_mode``: ``"masked"`` keeps the full layout and zeroes hidden entities (the observation
  sizes do not change); ``"compact"`` lists the visible entities nearest first and pads.

Examples:
    >>> simple_tag_obs_dims({"num_landmark_neighbors": 1, "knn_mode": "compact"})
    {'adversary': 14, 'agent': 12}
    >>> simple_tag_obs_dims({"num_landmark_neighbors": 1, "knn_mode": "masked"})
    {'adversary': 16, 'agent': 14}
    >>> check_controller_options({"radius": 0.5})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    torchrl_bv.data.errors.CollectionError: env_kwargs.radius=0.5: the scripted controllers ...
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import metadata as importlib_metadata
from types import ModuleType
from typing import Any

from torchrl_bv._checks import is_int, is_real
from torchrl_bv.data.errors import CollectionError

__all__ = [
    "OBSERVATION_DEFAULTS",
    "REFERENCE_V4_KWARGS",
    "SIMPLE_TAG_IDS",
    "WORLD_DEFAULTS",
    "canonical_kwargs",
    "check_controller_options",
    "installed_simple_tag_id",
    "simple_tag",
    "simple_tag_kwargs",
    "simple_tag_obs_dims",
]

SIMPLE_TAG_IDS = ("simple_tag_v4", "simple_tag_v3")
# The reference world: 1 prey, 3 predators, 2 obstacles, 25 steps per episode.
WORLD_DEFAULTS: dict[str, Any] = {
    "num_good": 1,
    "num_adversaries": 3,
    "num_obstacles": 2,
    "max_cycles": 25,
}
# Full observation. "masked" only matters once an option hides something; it keeps the
# observation layout that the models and the scripted controllers read.
OBSERVATION_DEFAULTS: dict[str, Any] = {
    "num_agent_neighbors": None,
    "num_landmark_neighbors": None,
    "radius": None,
    "knn_mode": "masked",
}
# v4 arguments that reproduce simple_tag_v3 (v4's defaults today; pinned against a change).
REFERENCE_V4_KWARGS: dict[str, Any] = {"curriculum": False, "terminate_on_success": False}
_V4_ONLY = ("radius", "knn_mode")
_KNN_MODES = ("masked", "compact")


def installed_simple_tag_id() -> str:
    """``"simple_tag_v4"`` for mpe2 >= 1.2, else ``"simple_tag_v3"`` (without importing mpe2).

    Examples:
        >>> installed_simple_tag_id() in SIMPLE_TAG_IDS
        True
    """
    try:
        major, minor = (int(p) for p in importlib_metadata.version("mpe2").split(".")[:2])
    except (importlib_metadata.PackageNotFoundError, ValueError):
        return SIMPLE_TAG_IDS[0]
    return SIMPLE_TAG_IDS[0] if (major, minor) >= (1, 2) else SIMPLE_TAG_IDS[1]


def simple_tag() -> tuple[ModuleType, str]:
    """The installed ``simple_tag`` module of mpe2 and its id (v4 preferred).

    Raises:
        CollectionError: mpe2 is missing or has neither version.
    """
    import mpe2

    for env_id in SIMPLE_TAG_IDS:
        try:
            return __import__(f"mpe2.{env_id}", fromlist=["parallel_env"]), env_id
        except ImportError:
            continue
    raise CollectionError(
        None,
        f"mpe2 {getattr(mpe2, '__version__', '?')} has neither simple_tag_v4 nor simple_tag_v3; "
        "install mpe2>=1.1,<1.3",
    )


def _with_defaults(defaults: Mapping[str, Any], kwargs: Mapping[str, Any]) -> dict[str, Any]:
    return {k: kwargs.get(k, v) for k, v in defaults.items()}


def _observation_options(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    options = _with_defaults(OBSERVATION_DEFAULTS, kwargs)
    for name in ("num_agent_neighbors", "num_landmark_neighbors"):
        value = options[name]
        if value is not None and (not is_int(value) or value < 1):
            raise CollectionError(
                None, f"env_kwargs.{name}: expected null or an integer >= 1, got {value!r}"
            )
    radius = options["radius"]
    if radius is not None and (not is_real(radius) or not 0 < radius < 1e30):
        raise CollectionError(
            None, f"env_kwargs.radius: expected null or a finite number > 0, got {radius!r}"
        )
    if options["knn_mode"] not in _KNN_MODES:
        raise CollectionError(
            None,
            f"env_kwargs.knn_mode: expected one of {', '.join(_KNN_MODES)}, "
            f"got {options['knn_mode']!r}",
        )
    return options


def canonical_kwargs(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """``kwargs`` with ``knn_mode`` at its default when no option hides anything.

    Two datasets with the same canonical arguments hold the same observations.

    Examples:
        >>> canonical_kwargs({"knn_mode": "compact"})["knn_mode"]
        'masked'
    """
    options = _observation_options(kwargs)
    hides = any(options[k] is not None for k in ("num_agent_neighbors", "num_landmark_neighbors"))
    if not (hides or options["radius"] is not None):
        options["knn_mode"] = OBSERVATION_DEFAULTS["knn_mode"]
    return {**kwargs, **options}


def simple_tag_obs_dims(kwargs: Mapping[str, Any]) -> dict[str, int]:
    """Observation sizes of ``simple_tag`` for constructor ``kwargs`` (mpe2's layout).

    Every agent sees ``[own velocity (2), own position (2), obstacles (2 each), other agents
    (2 each), velocities (2 each)]``. Fully observed, the velocities are those of the prey
    other than itself; with a ``compact`` option every agent slot has a velocity pair (zero
    for predators); ``masked`` keeps the full layout.

    Examples:
        >>> simple_tag_obs_dims({})
        {'adversary': 16, 'agent': 14}
        >>> simple_tag_obs_dims({"num_agent_neighbors": 2, "knn_mode": "compact"})
        {'adversary': 16, 'agent': 16}
    """
    world = _with_defaults(WORLD_DEFAULTS, kwargs)
    options = _observation_options(kwargs)
    good, adv, obstacles = world["num_good"], world["num_adversaries"], world["num_obstacles"]
    others = good + adv - 1
    compact = options["knn_mode"] == "compact"
    k_landmarks, k_agents = options["num_landmark_neighbors"], options["num_agent_neighbors"]
    landmark_slots = k_landmarks if compact and k_landmarks is not None else obstacles
    agent_slots = k_agents if compact and k_agents is not None else others
    filtered = k_agents is not None or options["radius"] is not None
    dims = {}
    for group, good_others in (("adversary", good), ("agent", good - 1)):
        velocity_slots = agent_slots if compact and filtered else good_others
        dims[group] = 4 + 2 * (landmark_slots + agent_slots + velocity_slots)
    return dims


def check_controller_options(kwargs: Mapping[str, Any]) -> None:
    """Refuse observation options that hide or reorder what the scripted controllers read.

    A predator reads the prey's slot, the prey reads every predator's slot (both by
    position in the full layout), so other agents must stay visible in their slots;
    obstacles are not read, so ``num_landmark_neighbors`` is always allowed.

    Raises:
        CollectionError: ``radius`` is set, or ``num_agent_neighbors`` hides an agent or,
            in ``compact`` mode, reorders them.
    """
    options = _observation_options(kwargs)
    if options["radius"] is not None:
        raise CollectionError(
            None,
            f"env_kwargs.radius={options['radius']}: the scripted controllers need every "
            "other agent, which a radius hides; use num_landmark_neighbors for partial "
            "observability with them",
        )
    k_agents = options["num_agent_neighbors"]
    if k_agents is None:
        return
    world = _with_defaults(WORLD_DEFAULTS, kwargs)
    others = world["num_good"] + world["num_adversaries"] - 1
    if options["knn_mode"] == "compact" or k_agents < others:
        raise CollectionError(
            None,
            f"env_kwargs.num_agent_neighbors={k_agents} (knn_mode={options['knn_mode']}): the "
            f"scripted controllers read all {others} other agents in their fixed slots; use "
            "num_landmark_neighbors for partial observability with them",
        )


def simple_tag_kwargs(env_id: str, kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """Constructor arguments of ``env_id`` for our ``kwargs`` (world and observation options).

    Options left at their defaults are not passed, so mpe2 1.1 (``simple_tag_v3``, which
    lacks ``radius`` and ``knn_mode``) builds the reference world too.

    Raises:
        CollectionError: an option this mpe2 release does not have.

    Examples:
        >>> simple_tag_kwargs("simple_tag_v4", {"num_landmark_neighbors": 1})
        ... # doctest: +NORMALIZE_WHITESPACE
        {'num_good': 1, 'num_adversaries': 3, 'num_obstacles': 2, 'max_cycles': 25,
         'num_landmark_neighbors': 1, 'knn_mode': 'masked', 'curriculum': False,
         'terminate_on_success': False}
    """
    world = _with_defaults(WORLD_DEFAULTS, kwargs)
    options = canonical_kwargs(_with_defaults(OBSERVATION_DEFAULTS, kwargs))
    passed = {k: v for k, v in options.items() if k != "knn_mode" and v is not None}
    if passed:
        passed["knn_mode"] = options["knn_mode"]
    if env_id == "simple_tag_v3":
        # v3's neighbour options are the compact form
        needs_v4 = [k for k in _V4_ONLY if k in passed and passed[k] != "compact"]
        if needs_v4:
            raise CollectionError(
                None,
                f"env_kwargs.{needs_v4[0]}: needs mpe2>=1.2 (simple_tag_v4); "
                "the installed mpe2 has simple_tag_v3",
            )
        passed.pop("knn_mode", None)
        return {**world, **passed}
    return {**world, **passed, **REFERENCE_V4_KWARGS}
