"""Start-up hook of sb3-qtopt, imported by ``sb3_qtopt.pth`` in site-packages at interpreter start.

It only puts a small finder on ``sys.meta_path``; nothing of sb3-qtopt, torch or gymnasium is imported
until a program imports ``gymnasium`` or ``rl_zoo3`` itself. Then, right after that module has run,
the matching function of :mod:`sb3_qtopt.zoo` is called:

- ``gymnasium``: register ``Excavation-v0`` (Gymnasium 1.x no longer loads entry-point plugins);
- ``rl_zoo3``: add ``qtopt`` to ``rl_zoo3.ALGOS`` (before any argparse ``choices`` are built);
- ``rl_zoo3.exp_manager``: read this package's ``hyperparams/*.yml`` when the user gave no ``--conf-file``;
- ``rl_zoo3.hyperparams_opt``: add the QtOpt Optuna sampler.

Programs that never import those modules pay one dictionary lookup per import. Set the environment
variable ``SB3_QTOPT_NO_AUTOLOAD=1`` to disable the hook entirely.
"""

from __future__ import annotations

import os
import sys

# Keep start-up cost near zero: importlib.abc alone pulls in importlib.resources, tempfile and typing
# (about 10 ms), so the finder and loader below use the duck-typed protocols instead, and the names
# used in annotations are imported for type checkers only (mypy treats TYPE_CHECKING as true).
TYPE_CHECKING = False
if TYPE_CHECKING:
    from importlib.machinery import ModuleSpec
    from types import ModuleType
    from typing import Any

# module imported by the program -> (module to import then, function of it to call with the module).
# Excavation-v0 is registered by importing excavation_env directly, not through sb3_qtopt (whose
# __init__ imports torch and SB3): a plain `import gymnasium` must stay as cheap as the env package.
_HOOKS: dict[str, tuple[str, str | None]] = {
    "gymnasium": ("excavation_env", None),
    "rl_zoo3": ("sb3_qtopt.zoo", "on_rl_zoo3_import"),
    "rl_zoo3.exp_manager": ("sb3_qtopt.zoo", "on_exp_manager_import"),
    "rl_zoo3.hyperparams_opt": ("sb3_qtopt.zoo", "on_hyperparams_opt_import"),
}


def _run_hook(fullname: str, module: ModuleType) -> None:
    import importlib  # already loaded by the interpreter's start-up: free

    target, function = _HOOKS[fullname]
    try:
        hook_module = importlib.import_module(target)
    except ImportError:  # the package was uninstalled but the .pth left behind: stay silent
        return
    if function is not None:
        getattr(hook_module, function)(module)


class _PostImportLoader:
    """Delegates to the real loader, then runs the hook once the module body has executed."""

    def __init__(self, loader: Any, fullname: str) -> None:
        self._loader = loader
        self._fullname = fullname

    def create_module(self, spec: ModuleSpec) -> ModuleType | None:
        return self._loader.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        # The module must see its real loader (importlib.resources, pickling, inspect use it).
        module.__loader__ = self._loader
        if module.__spec__ is not None:
            module.__spec__.loader = self._loader
        self._loader.exec_module(module)
        _run_hook(self._fullname, module)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._loader, name)


class _PostImportFinder:
    def find_spec(self, fullname: str, path: Any, target: Any = None) -> ModuleSpec | None:
        if fullname not in _HOOKS:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                break
        else:
            return None
        if spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        spec.loader = _PostImportLoader(spec.loader, fullname)  # type: ignore[assignment]  # duck-typed Loader
        return spec


def install() -> None:
    """Put the finder on ``sys.meta_path`` (idempotent) and hook modules already imported."""
    if os.environ.get("SB3_QTOPT_NO_AUTOLOAD"):
        return
    if not any(isinstance(finder, _PostImportFinder) for finder in sys.meta_path):
        sys.meta_path.insert(0, _PostImportFinder())
    for name in _HOOKS:
        if name in sys.modules:
            _run_hook(name, sys.modules[name])


install()
