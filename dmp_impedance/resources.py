"""Locating the package's installed data (parameter files under ``share/dmp_impedance``).

On a ROS 2 install (colcon build + ``source install/setup.bash``) the data lives in the ament
index share directory. In the README's virtual environment the package is installed in editable
mode, which installs no data files, so the source tree's ``config/`` is used instead.
"""
from __future__ import annotations

from pathlib import Path

PACKAGE = "dmp_impedance"
_SOURCE_SHARE = Path(__file__).resolve().parent.parent


def share_dir() -> Path:
    """Directory holding ``package.xml`` and ``config/`` for this package."""
    try:
        from ament_index_python.packages import (  # noqa: PLC0415 - optional at import time
            PackageNotFoundError,
            get_package_share_directory,
        )

        try:
            share = Path(get_package_share_directory(PACKAGE))
            if (share / "config").is_dir():
                return share
        except (PackageNotFoundError, ValueError, LookupError, OSError):  # OSError: AMENT_PREFIX_PATH unset
            pass
    except ImportError:
        pass
    return _SOURCE_SHARE


def config_path(*parts: str) -> Path:
    """Path of a file under the package's ``config/`` directory, e.g. ``config_path("goals", "x.yaml")``."""
    return share_dir().joinpath("config", *parts)
