"""setup.cfg: every Python package of the project is installed (a non-editable install has only those listed)."""

from __future__ import annotations

import configparser
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_every_package_folder_is_listed_in_setup_cfg() -> None:
    config = configparser.ConfigParser()
    config.read(ROOT / "setup.cfg")
    listed = {line.strip() for line in config["options"]["packages"].splitlines() if line.strip()}
    found = {
        ".".join(init.parent.relative_to(ROOT).parts)
        for top in ("sb3_qtopt", "excavation_env")
        for init in (ROOT / top).rglob("__init__.py")
        if "__pycache__" not in init.parts
    }
    assert found, "no package found: the test looks in the wrong place"
    # a package folder missing from setup.cfg installs without its modules (ModuleNotFoundError after pip install .)
    assert found <= listed, f"not in setup.cfg's packages: {sorted(found - listed)}"
