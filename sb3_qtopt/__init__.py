"""QT-Opt for Stable-Baselines3: CEM action search, twin critics, maxmin selection, CAT."""

from sb3_qtopt.common.cem import CEMResult, CEMSettings, cem_maximize
from sb3_qtopt.qtopt import CnnPolicy, MlpPolicy, MultiInputPolicy, QtOpt, QtOptPolicy
from sb3_qtopt.qtopt.regularizers import CAT, CriticRegularizer
from sb3_qtopt.version import __version__

__all__ = [
    "CAT",
    "CEMResult",
    "CEMSettings",
    "CnnPolicy",
    "CriticRegularizer",
    "MlpPolicy",
    "MultiInputPolicy",
    "QtOpt",
    "QtOptPolicy",
    "__version__",
    "cem_maximize",
]
