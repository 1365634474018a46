"""QT-Opt for Stable-Baselines3: CEM action search, twin critics, maxmin selection, CAT."""

from sb3_qtopt.common.cem import CEMResult, CrossEntropyMethod, cem_maximize
from sb3_qtopt.qtopt import CnnPolicy, MlpPolicy, MultiInputPolicy, QtOpt, QtOptPolicy
from sb3_qtopt.qtopt.regularizers import CAT, CriticRegularizer
from sb3_qtopt.version import __version__

__all__ = [
    "CAT",
    "CEMResult",
    "CnnPolicy",
    "CriticRegularizer",
    "CrossEntropyMethod",
    "MlpPolicy",
    "MultiInputPolicy",
    "QtOpt",
    "QtOptPolicy",
    "__version__",
    "cem_maximize",
]
