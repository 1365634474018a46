"""``Excavation-v0``: plan the bucket trajectories that clear a target area of soil, from depth images.

An open re-implementation of the task of Osa & Aizawa (IEEE Access 2022, Section V-A). See
``docs/environment.md`` for the model, the spaces, the reward and the parameters.
"""

from __future__ import annotations

import copy
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from excavation_env import geometry as geo
from excavation_env import soil
from excavation_env.bucket import ScoopResult, scoop
from excavation_env.checks import check_int, check_names, check_number
from excavation_env.config import ExcavationConfig

# Cells around the cut that the per-step settling covers: a 0.4 m wall at 35 degrees slumps ~0.6 m.
SETTLE_MARGIN = 6

RESET_OPTIONS = ("heights",)  # the keys ``reset(options=...)`` understands
# Least soil (m^3) in the target area of a height map that ``reset(options={"heights": ...})`` accepts (#23:
# without soil there, the episode would start complete). Any positive amount gives a well-defined progress,
# so this is not physics but a tolerance for "no soil": 1 cm^3 is under 2e-6 of a bucket (0.6 m^3) and under
# a twentieth of one cell covered 1 mm deep (0.15^2 m^2 x 1 mm = 2.25e-5 m^3), so no map meant to hold soil is
# refused, while float dust in a computed map (1e-16 m on each of the area's 1,204 cells: ~3e-15 m^3) counts
# as none (the env's own episodes leave the cells they clear at exactly 0: measured on scripted episodes).
MIN_TARGET_VOLUME = 1e-6
STATE_KEYS = (
    "heights",
    "soil",
    "steps",
    "initial_total",
    "initial_target",
    "initial_retention",
    "total_excavated",
    "last_scoop",
    "last_info",
    "rng",
)
STATE_NUMBERS = ("initial_total", "initial_target", "initial_retention", "total_excavated")  # floats of a state
SOIL_KEYS = ("hardness", "angle_of_repose", "soil_volume")  # the keys of ``state["soil"]``


def make_registered_env(render_mode: str | None = None, **kwargs: Any) -> ExcavationEnv:
    """Entry point of the registered ids (``gym.make("Excavation-v0", ...)``).

    The step limit of a registered env is Gymnasium's ``TimeLimit`` (``max_episode_steps``, 40 unless
    ``gym.make(..., max_episode_steps=N)`` says otherwise), so the env itself is built with
    ``max_steps=None``. Passing ``max_steps`` here would set a second limit that the ``TimeLimit`` does
    not know about, so it is refused (#11).

    :param render_mode: as for :class:`ExcavationEnv`.
    :param kwargs: the parameters of :class:`~excavation_env.config.ExcavationConfig` except ``max_steps``.
    :return: the env (``gym.make`` adds its wrappers around it).
    """
    if "max_steps" in kwargs:
        raise ValueError(
            f"`max_steps` is the limit of a directly constructed ExcavationEnv; with gym.make use "
            f"max_episode_steps={kwargs['max_steps']!r} (Gymnasium's TimeLimit) instead"
        )
    return ExcavationEnv(render_mode=render_mode, max_steps=None, **kwargs)


class ExcavationEnv(gym.Env[np.ndarray, np.ndarray]):
    """Excavation of a soil pile by an excavator that plans one bucket arc per step.

    The sections follow the docstrings of Gymnasium's own envs (e.g. ``classic_control/pendulum.py``);
    ``docs/environment.md`` describes the model in full.

    .. rubric:: Description

    An open re-implementation of the excavation task of Osa & Aizawa (IEEE Access 2022, Section V-A). An
    excavator stands at the bottom of a depth image of the soil in front of it. Each step, the agent
    plans one bucket trajectory, a circular arc, which a predefined controller digs; the soil then slumps
    to its angle of repose. The aim is to clear the target area (3.5-8 m from the swing axis, +-30 deg)
    in as few, full, buckets as possible, without digging the retention zone next to the machine. The
    registered levels (:data:`excavation_env.levels.LEVELS`) differ in the initial pile and in when an
    episode ends.

    .. rubric:: Action Space

    ``Box(-1, 1, (3,), float32)``, each component mapped linearly onto a range; out-of-range values are
    clipped, NaN/inf, a wrong shape or a non-float dtype raise.

    ===  ===================================  ===========  ==========
    Num  Action                               Min (-1)     Max (+1)
    ===  ===================================  ===========  ==========
    0    swing angle of the arc               -30 deg      +30 deg
    1    start reach of the arc               4 m          8 m
    2    penetration depth (arc sagitta)      0.05 m       0.6 m
    ===  ===================================  ===========  ==========

    .. rubric:: Observation Space

    ``Box(0, 255, (1, H, W), uint8)``, ``(H, W) = image_size`` (65 x 84): a depth image of the workspace
    seen from above. Pixels outside the sensor's sector are 0; soil height ``h`` (m above the hard floor)
    inside it maps to ``1 + round(254 * clip(h / 2 m, 0, 1))``.

    .. rubric:: Rewards

    The soil the scoop excavates, in units of bucket capacity (the bucket fill), in ``[0, 1]``.

    .. rubric:: Starting State

    A random settled landscape drawn from ``env.np_random`` at every ``reset(seed=...)``: the pile of
    ``pile_shape`` (``soil_volume`` m^3 in the target area) plus a ``retention_height`` layer in the
    retention zone, settled to the angle of repose; with ``domain_randomization``, the soil parameters
    are drawn per episode too. ``reset(options={"heights": array})`` starts from a given ``(50, 64)``
    height map instead, which must hold soil in the target area.

    .. rubric:: Episode End

    - Termination: a scoop fills the bucket less than ``min_fill`` (0.5 on ``Excavation-v0``).
    - Truncation: after 40 steps, by Gymnasium's ``TimeLimit`` (``max_episode_steps``) for an env from
      ``gym.make``, or by the env itself after ``max_steps`` steps for a directly constructed one (see
      :func:`make_registered_env`). Calling :meth:`step` after a termination, or after the env's own
      truncation, raises; after a ``TimeLimit`` truncation it does not (the wrapper, not the env, ends those).
    - ``info["is_success"]``: at least 90 % of the soil in the target area at the reset is removed
      (``info["task_progress"] >= 0.9``).

    .. rubric:: Arguments

    ``gym.make(level_id, render_mode=None, **kwargs)`` or ``ExcavationEnv(render_mode=None, **kwargs)``
    with the parameters of :class:`excavation_env.config.ExcavationConfig` (``image_size``,
    ``max_steps``, ``soil_volume``, ``pile_shape``, ``trench_width``, ``pile_margin``,
    ``hardness``, ``angle_of_repose``, ``bucket_capacity``, ``bucket_width``, ``max_cut_depth``,
    ``stroke_length``, ``retention_height``, ``min_fill``, ``settle_sweeps``, ``domain_randomization``).
    A registered level's defining settings (:attr:`excavation_env.levels.Level.settings`) cannot be
    overridden through ``gym.make``; an unknown keyword raises with a did-you-mean suggestion.
    ``render_mode``: ``None``, ``"rgb_array"`` (a numpy-drawn picture) or ``"human"`` (pygame window).

    .. rubric:: Version History

    Each registered id is a version; its episodes are pinned by the fingerprint tests.

    - ``Excavation-v0``: the task of the paper, 1-3 mounds (or ``pile_shape="layer"``/``"mixed"``).
    - ``ExcavationOrder-v0``: the mounds replaced by a layer cut into three blocks by two radial trenches,
      where the digging order decides (#12).
    - ``ExcavationOrder-v1``: ``ExcavationOrder-v0`` in a thinner pile (9 m^3) kept 1.2 m clear of the
      border, ending below a fifth of a bucket, so that the search-based upper bound clears 90 % with a
      margin (#23).
    - ``ExcavationTrench80cm-v0``, ``ExcavationTrench100cm-v0``: ``ExcavationOrder-v1`` with narrower
      trenches, the dial between ``Excavation-v0`` and ``ExcavationOrder-v1`` (#23).

    :param render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
    :param kwargs: the parameters of :class:`excavation_env.config.ExcavationConfig`.
    """

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 4}

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        super().__init__()
        check_names("argument(s) of the Excavation env", kwargs, ExcavationConfig.__dataclass_fields__)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"`render_mode` must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.render_mode = render_mode
        self.config = ExcavationConfig(**kwargs)
        height, width = self.config.image_size
        self.observation_space = spaces.Box(0, 255, (1, height, width), np.uint8)
        self.action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)

        self._x, self._y = geo.cell_centres()
        self._target = geo.target_mask(self._x, self._y)
        self._retention = geo.retention_mask(self._x, self._y)
        # The image covers the same rectangle as the soil grid; bilinear resampling is two small matrix
        # products, cheaper than any per-pixel gather.
        u = (np.arange(height) + 0.5) * (geo.N_ROWS / height) - 0.5
        v = (np.arange(width) + 0.5) * (geo.N_COLS / width) - 0.5
        self._rows_to_image = geo.interpolation_matrix(height, np.arange(geo.N_ROWS, dtype=float), u)
        self._cols_to_image = geo.interpolation_matrix(width, np.arange(geo.N_COLS, dtype=float), v).T.copy()
        px = -geo.X_MAX + (np.arange(width) + 0.5) * (2 * geo.X_MAX / width)
        py = geo.Y_MAX - (np.arange(height) + 0.5) * ((geo.Y_MAX - geo.Y_MIN) / height)
        pxx, pyy = np.meshgrid(px, py)
        self._image_outside = ~geo.sensor_mask(pxx, pyy)

        self._heights = np.zeros((geo.N_ROWS, geo.N_COLS))
        self._soil: dict[str, float] = {}
        self._steps = 0
        self._initial_total = 0.0
        self._initial_target = 0.0
        self._initial_retention = 0.0
        self._total_excavated = 0.0
        self._last_scoop: ScoopResult | None = None
        self._last_info: dict[str, Any] = {}
        self._window: Any = None
        self._clock: Any = None

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode on a random landscape (or on ``options["heights"]``, an ``(50, 64)`` array of
        soil heights in metres, for scripted experiments and tests)."""
        if options is not None:
            if not isinstance(options, dict):
                raise TypeError(f"`options` must be a dict or None, got {type(options).__name__}")
            check_names("reset option(s)", options, RESET_OPTIONS)  # a typo would be ignored silently (#12)
        super().reset(seed=seed)
        cfg = self.config
        soil_params = {"hardness": cfg.hardness, "angle_of_repose": cfg.angle_of_repose, "soil_volume": cfg.soil_volume}
        if cfg.domain_randomization:
            for name, (low, high) in sorted(cfg.domain_randomization.items()):
                soil_params[name] = float(self.np_random.uniform(low, high))
        self._soil = soil_params
        heights = (options or {}).get("heights")
        if heights is None:
            episode_cfg = cfg.with_soil(**soil_params)
            self._heights = soil.random_landscape(self.np_random, episode_cfg, self._x, self._y)
        else:
            heights = self._check_heights(heights)
            if float(heights[self._target].sum()) * geo.CELL**2 <= MIN_TARGET_VOLUME:
                # task progress is relative to the soil in the target area: without any, the episode would
                # start complete and report success before the first step (#23)
                raise ValueError(
                    f"`options['heights']` holds no soil in the target area (at most {MIN_TARGET_VOLUME:g} m^3), so "
                    "the episode would start already successful; put soil in the target area"
                )
            self._heights = heights
        self._steps = 0
        self._initial_total = self._volume()
        self._initial_target = self._volume(self._target)
        self._initial_retention = self._volume(self._retention)
        self._total_excavated = 0.0
        self._last_scoop = None
        self._last_info = self._info(0.0, 0.0, 0.0)
        if self.render_mode == "human":
            self.render()
        return self._observation(), dict(self._last_info)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Dig one scoop along the arc that ``action`` plans, let the soil settle, and observe.

        :param action: float array of shape ``(3,)``; values outside ``[-1, 1]`` are clipped.
        :return: ``(observation, reward, terminated, truncated, info)``; the reward is the bucket fill in
            ``[0, 1]``, ``terminated`` means the fill was below ``min_fill``, ``truncated`` that ``max_steps``
            steps were taken.
        """
        if not self._soil:
            raise RuntimeError("Call reset() before step()")
        if self._ended():
            # Gymnasium's own envs warn here (stepping after the end is undefined behaviour); an error is
            # clearer, as a reward after the end would be counted into a return silently (#23)
            raise RuntimeError(
                "step() called after the episode ended (terminated=True, or truncated=True at the env's own "
                "max_steps); call reset() first"
            )
        cfg = self.config
        result = self._dig(self._heights, action)
        if result.excavated > 0 and cfg.settle_sweeps > 0:
            rows, cols = self._settle_window(result)
            soil.settle(self._heights, soil.max_step(self._soil["angle_of_repose"]), cfg.settle_sweeps, rows, cols)
        self._steps += 1
        self._total_excavated += result.excavated
        self._last_scoop = result
        fill = self._fill(result.excavated)
        terminated = fill < cfg.min_fill
        truncated = cfg.max_steps is not None and self._steps >= cfg.max_steps
        self._last_info = self._info(fill, result.excavated, result.prevented)
        if self.render_mode == "human":
            self.render()
        return self._observation(), fill, terminated, truncated, dict(self._last_info)

    def render(self) -> np.ndarray | None:
        """``"rgb_array"``: an ``(H, W, 3)`` uint8 picture; ``"human"``: draw it in a pygame window."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'.")
            return None
        from excavation_env.render import draw_frame

        frame = draw_frame(self)
        if self.render_mode == "rgb_array":
            return frame
        self._show(frame)
        return None

    def close(self) -> None:
        if self._window is not None:
            import pygame

            pygame.display.quit()
            pygame.quit()
            self._window = None
            self._clock = None

    # ------------------------------------------------------------------ state snapshots
    def predict_fill(self, action: np.ndarray) -> float:
        """The reward ``step(action)`` would give now, without changing the state (a one-step look-ahead).

        The bucket fill depends on the scoop only (settling comes after it), so this digs a copy of the
        heights and neither settles nor renders.

        :param action: float array of shape ``(3,)``; values outside ``[-1, 1]`` are clipped.
        :return: the bucket fill in ``[0, 1]``
        """
        if not self._soil:
            raise RuntimeError("Call reset() before predict_fill()")
        return self._fill(self._dig(self._heights.copy(), action).excavated)

    def _dig(self, heights: np.ndarray, action: Any) -> ScoopResult:
        """Scoop ``heights`` in place along the arc that ``action`` plans (no settling)."""
        phi, reach, sag = geo.action_to_arc(self._check_action(action))
        cfg = self.config
        return scoop(
            heights,
            self._x,
            self._y,
            phi,
            reach,
            sag,
            capacity=cfg.bucket_capacity,
            width=cfg.bucket_width,
            stroke_length=cfg.stroke_length,
            cut_depth=cfg.max_cut_depth / self._soil["hardness"],
        )

    def _ended(self) -> bool:
        """Whether the last step ended the episode: terminated (fill below ``min_fill``) or truncated at the
        env's own ``max_steps`` (derived from the state, so that :meth:`set_state` restores it too)."""
        if self._steps == 0:
            return False
        cfg = self.config
        return self._last_info["bucket_fill"] < cfg.min_fill or (cfg.max_steps is not None and self._steps >= cfg.max_steps)

    def _fill(self, excavated: float) -> float:
        return min(max(excavated / self.config.bucket_capacity, 0.0), 1.0)

    @staticmethod
    def _settle_window(result: ScoopResult) -> tuple[tuple[int, int], tuple[int, int]]:
        """Rows and columns that settling after ``result`` has to visit: the scooped box plus a margin."""
        rows = (max(result.rows[0] - SETTLE_MARGIN, 0), min(result.rows[1] + SETTLE_MARGIN, geo.N_ROWS))
        cols = (max(result.cols[0] - SETTLE_MARGIN, 0), min(result.cols[1] + SETTLE_MARGIN, geo.N_COLS))
        return rows, cols

    def get_state(self) -> dict[str, Any]:
        """A copy of the complete simulator state (height map, counters, RNG); cheap (~5 us)."""
        return {
            "heights": self._heights.copy(),
            "soil": dict(self._soil),
            "steps": self._steps,
            "initial_total": self._initial_total,
            "initial_target": self._initial_target,
            "initial_retention": self._initial_retention,
            "total_excavated": self._total_excavated,
            "last_scoop": self._last_scoop,
            "last_info": dict(self._last_info),
            "rng": copy.deepcopy(self.np_random.bit_generator.state),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state returned by :meth:`get_state` (the state itself is not modified).

        :param state: a dict with the keys of :data:`STATE_KEYS`, as :meth:`get_state` returns it.
        :raises TypeError: if ``state`` is not a dict.
        :raises ValueError: if keys are missing, naming them, or the height map is invalid.
        """
        if not isinstance(state, dict):
            raise TypeError(f"`state` must be a dict from get_state(), got {type(state).__name__}")
        missing = [key for key in STATE_KEYS if key not in state]
        if missing:  # not a bare KeyError half-way through the restore (#12)
            raise ValueError(f"`state` lacks the key(s) {missing}; pass a dict returned by get_state()")
        # check everything before restoring anything: a string is never a number here either (#23)
        heights = self._check_heights(state["heights"])
        soil_state = state["soil"]
        if not isinstance(soil_state, dict) or sorted(soil_state) != sorted(SOIL_KEYS):
            raise ValueError(f"`state['soil']` must be a dict with the keys {list(SOIL_KEYS)}, got {soil_state!r}")
        soil_params = {key: check_number(f"state['soil'][{key!r}]", soil_state[key]) for key in SOIL_KEYS}
        steps = check_int("state['steps']", state["steps"], 0)
        numbers = {key: check_number(f"state[{key!r}]", state[key]) for key in STATE_NUMBERS}
        if not isinstance(state["last_info"], dict) or "bucket_fill" not in state["last_info"]:
            raise ValueError(f"`state['last_info']` must be the info dict of get_state(), got {state['last_info']!r}")
        check_number("state['last_info']['bucket_fill']", state["last_info"]["bucket_fill"])
        self._restore({**state, "heights": heights, "soil": soil_params, "steps": steps, **numbers})

    def _restore(self, state: dict[str, Any]) -> None:
        """:meth:`set_state` without its checks, for states that :meth:`get_state` of this env returned: the
        planners' path (:class:`~excavation_env.planning.RolloutPlanner` restores a snapshot before every
        candidate and rollout). The height map and the dicts are copied, so the state can be restored again.
        """
        self._heights = state["heights"].copy()  # step() digs the height map in place
        self._soil = dict(state["soil"])
        self._steps = state["steps"]
        self._initial_total = state["initial_total"]
        self._initial_target = state["initial_target"]
        self._initial_retention = state["initial_retention"]
        self._total_excavated = state["total_excavated"]
        self._last_scoop = state["last_scoop"]
        self._last_info = dict(state["last_info"])
        # the setter reads the dict into the generator (it keeps no reference to it), as for a copy
        self.np_random.bit_generator.state = state["rng"]

    # ------------------------------------------------------------------ read-only views
    @property
    def heights(self) -> np.ndarray:
        """Soil height map (m above the hard floor), shape ``(50, 64)``, row 0 farthest; read-only view."""
        view = self._heights.view()
        view.flags.writeable = False
        return view

    @property
    def soil_parameters(self) -> dict[str, float]:
        """Soil parameters of the current episode (after domain randomization)."""
        return dict(self._soil)

    @property
    def last_scoop(self) -> ScoopResult | None:
        return self._last_scoop

    @property
    def total_excavated(self) -> float:
        """Soil volume (m^3) dumped since the reset."""
        return self._total_excavated

    @property
    def initial_volume(self) -> float:
        """Total soil volume (m^3) on the grid at the reset."""
        return self._initial_total

    def soil_volume(self) -> float:
        """Total soil volume (m^3) on the grid now (``initial_volume == soil_volume() + total_excavated``)."""
        return self._volume()

    # ------------------------------------------------------------------ helpers
    def _volume(self, mask: np.ndarray | None = None) -> float:
        heights = self._heights if mask is None else self._heights[mask]
        return float(heights.sum()) * geo.CELL**2

    def _info(self, fill: float, excavated: float, prevented: float) -> dict[str, Any]:
        remaining = self._volume(self._target)
        progress = 1.0 - remaining / self._initial_target if self._initial_target > 0 else 1.0
        progress = min(max(progress, 0.0), 1.0)
        retained = self._volume(self._retention) / self._initial_retention if self._initial_retention > 0 else 1.0
        return {
            "task_progress": progress,
            "is_success": bool(progress >= 0.9),
            "bucket_fill": fill,
            "excavated": excavated,
            "retention_violation": prevented,
            "retained_fraction": retained,
            "total_excavated": self._total_excavated,
        }

    def _observation(self) -> np.ndarray:
        image = self._rows_to_image @ self._heights @ self._cols_to_image
        image *= 254.0 / geo.HEIGHT_RANGE
        np.clip(image, 0.0, 254.0, out=image)
        pixels = np.rint(image).astype(np.uint8)
        pixels += 1
        pixels[self._image_outside] = 0
        return pixels[None]

    def _check_action(self, action: Any) -> np.ndarray:
        array = np.asarray(action)
        if not np.issubdtype(array.dtype, np.floating):
            raise TypeError(f"Excavation-v0 actions must be float arrays of shape (3,), got dtype {array.dtype}")
        if array.shape != (3,):
            raise ValueError(f"Excavation-v0 actions must have shape (3,), got shape {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"Excavation-v0 actions must be finite, got {array!r}")
        # Out-of-range values are clipped, like SB3 does for its own policies' actions.
        return np.clip(array.astype(np.float64), -1.0, 1.0)

    @staticmethod
    def _check_heights(heights: Any) -> np.ndarray:
        array = np.array(heights, dtype=np.float64)
        if array.shape != (geo.N_ROWS, geo.N_COLS):
            raise ValueError(f"`heights` must have shape {(geo.N_ROWS, geo.N_COLS)}, got {array.shape}")
        if not np.all(np.isfinite(array)) or np.any(array < 0):
            raise ValueError("`heights` must be finite and >= 0 (metres above the hard floor)")
        return array

    def _show(self, frame: np.ndarray) -> None:
        try:
            import pygame
        except ImportError as error:  # pragma: no cover - depends on the installation
            raise gym.error.DependencyNotInstalled(
                'render_mode="human" needs pygame: pip install pygame (or use render_mode="rgb_array")'
            ) from error
        if self._window is None:
            pygame.init()
            pygame.display.init()
            self._window = pygame.display.set_mode((frame.shape[1], frame.shape[0]))
            pygame.display.set_caption("Excavation-v0")
            self._clock = pygame.time.Clock()
        surface = pygame.surfarray.make_surface(np.ascontiguousarray(frame.transpose(1, 0, 2)))
        self._window.blit(surface, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        self._clock.tick(self.metadata["render_fps"])

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_window"] = None  # pygame surfaces do not pickle
        state["_clock"] = None
        return state
