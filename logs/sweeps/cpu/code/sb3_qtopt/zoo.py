"""RL Zoo and Gymnasium integration: everything the start-up hook does, in one place.

rl-zoo3 has no plugin mechanism for new algorithms (``ALGOS`` and the argparse ``choices`` are fixed at
import) and Gymnasium 1.x no longer loads environment plugins from entry points. The installed file
``sb3_qtopt.pth`` imports :mod:`_sb3_qtopt_autoload`, which calls the ``on_*_import`` functions below
right after the corresponding module has been imported by the user's program, so that

- ``python -m rl_zoo3.train --algo qtopt --env Excavation-v0`` (and ``enjoy``, ``record_video``,
  ``-optimize``) work as written, with no wrapper script;
- ``--algo td3`` / ``--algo sac`` on ``Excavation-v0`` read this package's hyperparameter files;
- ``gym.make("Excavation-v0")`` works after ``import gymnasium`` alone.

Each function can also be called by hand (for example :func:`register` in a notebook started with
``SB3_QTOPT_NO_AUTOLOAD=1``). Everything here tolerates missing attributes in other RL Zoo versions:
an integration step that cannot be applied emits a warning instead of breaking the Zoo.
"""

from __future__ import annotations

import functools
import inspect
import warnings
from pathlib import Path
from types import ModuleType
from typing import Any

ALGO_NAME = "qtopt"


def hyperparams_dir() -> Path:
    """Folder with this package's RL Zoo YAML files (``qtopt.yml``, ``td3.yml``, ``sac.yml``)."""
    installed = Path(__file__).parent / "hyperparams"
    if installed.is_dir():
        return installed
    # Source checkout that was not installed: the files are in the top-level hyperparams/ folder.
    return Path(__file__).parent.parent / "hyperparams"


@functools.cache
def _env_ids_in(path: Path) -> frozenset[str]:
    import yaml

    with open(path) as file:
        content = yaml.safe_load(file) or {}
    return frozenset(content)


def config_for(algo: str, env_id: str) -> str | None:
    """Path of this package's hyperparameter file for ``algo`` if it should replace the Zoo's default.

    QtOpt always uses this package's file (the Zoo has none). Other algorithms use it only for the
    environments it lists (``Excavation-v0``), so the Zoo's own tuned entries stay in charge elsewhere.
    """
    path = hyperparams_dir() / f"{algo}.yml"
    if not path.is_file():
        return None
    if algo == ALGO_NAME or env_id in _env_ids_in(path):
        return str(path)
    return None


def on_gymnasium_import(gymnasium: ModuleType) -> None:
    """Register ``Excavation-v0`` (the env package registers itself idempotently on import)."""
    import excavation_env  # noqa: F401


def on_rl_zoo3_import(rl_zoo3: ModuleType) -> None:
    """Add QtOpt to ``rl_zoo3.ALGOS`` (the same dict object as ``rl_zoo3.utils.ALGOS``)."""
    from sb3_qtopt import QtOpt

    algos = getattr(rl_zoo3, "ALGOS", None)
    if not isinstance(algos, dict):
        warnings.warn("sb3_qtopt: rl_zoo3.ALGOS not found, '--algo qtopt' is unavailable", stacklevel=2)
        return
    algos.setdefault(ALGO_NAME, QtOpt)


def on_exp_manager_import(exp_manager: ModuleType) -> None:
    """Make ``ExperimentManager`` read this package's YAML files when no ``--conf-file`` is given."""
    manager_cls = getattr(exp_manager, "ExperimentManager", None)
    if manager_cls is None or getattr(manager_cls.__init__, "_sb3_qtopt_patched", False):
        return
    original_init = manager_cls.__init__
    signature = inspect.signature(original_init)

    @functools.wraps(original_init)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        original_init(self, *args, **kwargs)
        if signature.bind(self, *args, **kwargs).arguments.get("config") is None:
            path = config_for(self.algo, self.env_name.gym_id)
            if path is not None:
                self.config = path

    __init__._sb3_qtopt_patched = True  # type: ignore[attr-defined]
    manager_cls.__init__ = __init__


def on_hyperparams_opt_import(hyperparams_opt: ModuleType) -> None:
    """Register the QtOpt Optuna sampler and converter used by ``-optimize`` and ``--trial-id``."""
    from sb3_qtopt.hyperparams_opt import convert_qtopt_params, sample_qtopt_params

    for table, function in (("HYPERPARAMS_SAMPLER", sample_qtopt_params), ("HYPERPARAMS_CONVERTER", convert_qtopt_params)):
        mapping = getattr(hyperparams_opt, table, None)
        if isinstance(mapping, dict):
            mapping.setdefault(ALGO_NAME, function)
        else:
            warnings.warn(f"sb3_qtopt: rl_zoo3.hyperparams_opt.{table} not found, -optimize is unavailable", stacklevel=2)


def register() -> None:
    """Apply every integration step now, for programs started with ``SB3_QTOPT_NO_AUTOLOAD=1``."""
    import importlib

    for name, hook in (
        ("gymnasium", on_gymnasium_import),
        ("rl_zoo3", on_rl_zoo3_import),
        ("rl_zoo3.exp_manager", on_exp_manager_import),
        ("rl_zoo3.hyperparams_opt", on_hyperparams_opt_import),
    ):
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        hook(module)
