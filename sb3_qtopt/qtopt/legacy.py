"""The QtOpt arguments of earlier versions that set the policy's CEM search, and their new place.

Until the CEM settings became :class:`~sb3_qtopt.common.cem.CEMSettings` in ``policy_kwargs``, QtOpt took
``cem_samples``, ``cem_elites``, ``cem_iterations``, ``cem_output``, ``cem_dtype`` and ``action_selection`` as
its own arguments and copied them into ``policy_kwargs``. They still work, with a ``FutureWarning`` that gives
the new spelling, so that scripts, RL Zoo YAML files and stored sweep specifications of those versions run
unchanged; files saved by them (which hold the settings as attributes and in ``policy_kwargs``) load without a
warning. Remove this module, and its uses in :mod:`sb3_qtopt.qtopt.qtopt`, with the deprecation.
"""

import warnings
from collections.abc import Mapping
from typing import Any

from sb3_qtopt.common.cem import CEMSettings

#: QtOpt arguments before the CEM settings moved into ``policy_kwargs`` -> the ``CEMSettings`` field they set
#: (``action_selection`` is a policy argument of its own). Still accepted, with a ``FutureWarning``, and read
#: from the files saved by those versions (which hold them as attributes and in ``policy_kwargs``).
LEGACY_CEM_ARGS = {
    "cem_samples": "samples",
    "cem_elites": "elites",
    "cem_iterations": "iterations",
    "cem_output": "output",
    "cem_dtype": "dtype",
}
LEGACY_POLICY_ARGS = (*LEGACY_CEM_ARGS, "action_selection")


def legacy_policy_kwargs(policy_kwargs: dict[str, Any], legacy: dict[str, Any]) -> dict[str, Any]:
    """
    ``policy_kwargs`` with the legacy QtOpt arguments ``legacy`` (:data:`LEGACY_POLICY_ARGS`) moved to their
    place: ``cem`` (a dict of :class:`~sb3_qtopt.common.cem.CEMSettings` fields) and ``action_selection``.

    Legacy keys inside ``policy_kwargs`` itself (where files saved by those versions hold a copy of the
    arguments) are moved too. ``legacy`` wins over both, field by field, as the more specific setting: the RL
    Zoo's ``-params cem_samples:16`` over the YAML's ``policy_kwargs: {cem: {samples: 64, ...}}``, and
    ``load(path, cem_samples=16)`` over the saved settings, as those versions did.

    :param policy_kwargs: The policy keyword arguments (not modified)
    :param legacy: Legacy argument name -> value
    :return: new policy keyword arguments without legacy names
    """
    kwargs = dict(policy_kwargs)
    legacy = {**{name: kwargs.pop(name) for name in LEGACY_POLICY_ARGS if name in kwargs}, **legacy}
    if not legacy:
        return kwargs
    cem = kwargs.get("cem")
    if cem is not None and not isinstance(cem, Mapping):
        cem = CEMSettings.from_value(cem).to_dict()  # a CEMSettings sets every field (anything else: its ValueError)
    cem = dict(cem or {})
    for name, value in legacy.items():
        if name in LEGACY_CEM_ARGS:
            cem[LEGACY_CEM_ARGS[name]] = value
        else:
            kwargs[name] = value
    if cem:
        kwargs["cem"] = cem
    return kwargs


def warn_legacy(legacy: dict[str, Any]) -> None:
    """A ``FutureWarning`` for deprecated arguments, with their new spelling."""
    if legacy:
        warnings.warn(
            f"QtOpt's arguments {sorted(legacy)} are deprecated and will be removed: give "
            f"policy_kwargs={legacy_policy_kwargs({}, legacy)!r} instead (see sb3_qtopt.CEMSettings)",
            FutureWarning,
            stacklevel=3,
        )
