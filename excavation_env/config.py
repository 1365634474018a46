"""Parameters of the excavation simulator and their validation.

All lengths are in metres, volumes in cubic metres and angles in degrees unless stated otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from excavation_env.checks import check_int, check_pair, check_range

PILE_SHAPES = ("mounds", "layer", "mixed", "trenches")

# Soil parameters that ``domain_randomization`` may draw per episode, with the default ranges used
# when ``domain_randomization=True``.
DEFAULT_RANDOMIZATION: dict[str, tuple[float, float]] = {
    "hardness": (0.8, 1.25),
    "angle_of_repose": (30.0, 40.0),
    "soil_volume": (12.0, 14.4),
}

# Valid ranges of the numeric parameters: (low, high, include_low, include_high). The upper bounds keep
# the pile and the bucket inside the ~9 x 7.5 m workspace; a stroke of at least 1.5 m keeps the arc
# shallower than a semicircle for the deepest penetration (0.6 m). The lower bounds exclude degenerate
# sizes (#12): a cutting edge at least two cells (0.3 m) wide always covers grid cells, a pile of at
# least 0.5 m^3, a bucket of at least 0.05 m^3 and a cut of at least 0.05 m below the surface are
# resolved by the 0.15 m grid, and hardness at most 100x the nominal. The soil entries also bound the
# ``domain_randomization`` ranges.
BOUNDS: dict[str, tuple[float, float, bool, bool]] = {
    "soil_volume": (0.5, 60.0, True, True),
    "hardness": (0.01, 100.0, True, True),
    "bucket_capacity": (0.05, 20.0, True, True),
    "bucket_width": (0.3, 2.5, True, True),
    "max_cut_depth": (0.05, 2.0, True, True),
    "stroke_length": (1.5, 6.0, True, True),
    "angle_of_repose": (5.0, 60.0, False, False),
    "retention_height": (0.0, 2.0, True, True),
    "min_fill": (0.0, 1.0, True, True),
    "trench_width": (0.0, 3.0, True, True),
    "pile_margin": (0.15, 2.0, True, True),
}


def _check_image_size(size: Any) -> tuple[int, int]:
    if (
        not isinstance(size, (tuple, list, np.ndarray))
        or len(size) != 2
        or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in size)
    ):
        raise ValueError(f"`image_size` must be a pair of ints (H, W), got {size!r}")
    if min(size) < 8 or max(size) > 1024:
        raise ValueError(f"`image_size` entries must be in [8, 1024], got {tuple(size)!r}")
    return int(size[0]), int(size[1])


@dataclass(frozen=True)
class ExcavationConfig:
    """Configuration of ``Excavation-v0`` (every field is a ``gym.make`` keyword argument).

    :param image_size: ``(H, W)`` of the depth image observation, each at least 8 pixels.
    :param max_steps: step limit of a directly constructed env (``ExcavationEnv(...)``), which then returns
        ``truncated=True`` itself when it is reached; ``None``: no limit of its own. ``gym.make`` builds the
        env with ``None`` and puts Gymnasium's ``TimeLimit`` (``max_episode_steps``) in charge instead, and
        refuses ``max_steps`` so that the two limits cannot disagree (#11).
    :param soil_volume: volume (m^3) of the initial pile in the target area (before it settles; the
        settled pile keeps the total volume, a few per cent may slide outside the target area).
    :param pile_shape: ``"mounds"`` (1-3 random overlapping heaps), ``"layer"`` (an uneven layer over
        the whole target area), ``"mixed"`` (one of the two, drawn per episode) or ``"trenches"`` (the
        layer split into three blocks by two radial trenches; the pile of ``ExcavationOrder-v0``).
    :param trench_width: width (m, arc distance, before settling) of the two radial trenches of the
        ``"trenches"`` pile, in [0, 3] (1.8 m: the order levels; the dial levels are narrower); ignored by
        the other piles.
    :param pile_margin: width (m) over which every pile is tapered to zero at the border of the target
        area, before it settles (0.6 m).
    :param hardness: soil hardness (dimensionless, 1 = nominal); the bucket can cut at most
        ``max_cut_depth / hardness`` metres below the soil surface.
    :param angle_of_repose: angle of repose of the soil in degrees, in (5, 60); steeper slopes slump.
    :param bucket_capacity: bucket capacity (m^3); the reward is the excavated volume in these units.
    :param bucket_width: width of the bucket's cutting edge (m).
    :param max_cut_depth: maximum cut depth below the surface at hardness 1 (m).
    :param stroke_length: chord length of the bucket's arc trajectory (m), in [1.5, 6].
    :param retention_height: thickness (m) of the soil layer in the retention zone near the machine.
    :param min_fill: the episode terminates when a scoop fills the bucket less than this fraction.
    :param settle_sweeps: relaxation sweeps per step that let the soil slump to the angle of repose.
    :param domain_randomization: ``None``/``False`` (fixed parameters), ``True`` (draw ``hardness``,
        ``angle_of_repose`` and ``soil_volume`` per episode from ``DEFAULT_RANDOMIZATION``), or a dict
        mapping some of those names to ``(low, high)`` ranges drawn uniformly at every reset.
    """

    image_size: tuple[int, int] = (65, 84)
    max_steps: int | None = 40
    soil_volume: float = 13.2
    pile_shape: str = "mounds"
    trench_width: float = 1.8
    pile_margin: float = 0.6
    hardness: float = 1.0
    angle_of_repose: float = 35.0
    bucket_capacity: float = 0.6
    bucket_width: float = 1.0
    max_cut_depth: float = 0.4
    stroke_length: float = 3.0
    retention_height: float = 0.25
    min_fill: float = 0.5
    settle_sweeps: int = 8
    domain_randomization: dict[str, tuple[float, float]] | None = field(default=None)

    def __post_init__(self) -> None:
        # Frozen dataclass: store the normalised values through object.__setattr__.
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        put("image_size", _check_image_size(self.image_size))
        if self.max_steps is not None:
            put("max_steps", check_int("max_steps", self.max_steps, 1))
        put("settle_sweeps", check_int("settle_sweeps", self.settle_sweeps, 0))
        for name, bounds in BOUNDS.items():
            put(name, check_range(name, getattr(self, name), *bounds))
        if self.pile_shape not in PILE_SHAPES:
            raise ValueError(f"`pile_shape` must be one of {PILE_SHAPES}, got {self.pile_shape!r}")
        put("domain_randomization", self._check_randomization(self.domain_randomization))

    @staticmethod
    def _check_randomization(value: Any) -> dict[str, tuple[float, float]] | None:
        if value is None or value is False:
            return None
        if value is True:
            return dict(DEFAULT_RANDOMIZATION)
        if not isinstance(value, dict):
            raise ValueError(f"`domain_randomization` must be None, a bool or a dict, got {value!r}")
        checked: dict[str, tuple[float, float]] = {}
        for key, bounds in value.items():
            if key not in DEFAULT_RANDOMIZATION:
                raise ValueError(f"`domain_randomization` key {key!r} is not one of {tuple(DEFAULT_RANDOMIZATION)}")
            low, high = check_pair(f"domain_randomization[{key!r}]", bounds)
            # both ends within the bounds of the plain parameter
            checked[key] = (
                check_range(f"domain_randomization[{key!r}] low", low, *BOUNDS[key]),
                check_range(f"domain_randomization[{key!r}] high", high, *BOUNDS[key]),
            )
        return checked

    def with_soil(self, **soil: float) -> ExcavationConfig:
        """A copy with some soil parameters replaced (used for per-episode randomization)."""
        return replace(self, **soil)  # type: ignore[arg-type]
