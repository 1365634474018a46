from sb3_qtopt.qtopt.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, QtOptPolicy
from sb3_qtopt.qtopt.qtopt import QtOpt

__all__ = ["CnnPolicy", "MlpPolicy", "MultiInputPolicy", "QtOpt", "QtOptPolicy"]
