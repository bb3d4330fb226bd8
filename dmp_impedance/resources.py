"""Locating the package's installed data (parameter files under ``share/dmp_impedance``).

On a ROS 2 install (colcon build + ``source install/setup.bash``) the data lives in the ament
index share directory. In the README's virtual environment the package is installed in editable
mode, which installs no data files, so the source tree's ``config/`` is used instead.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import MutableMapping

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


#: Environment variables that name a Fast DDS XML profiles file (Fast DDS 2.x reads the first,
#: 3.x the second); either one set, even to "", is the user's choice and is left alone.
DDS_PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def dds_profile_path() -> Path:
    """The package's Fast DDS profile, ``config/dds/dmp_impedance.xml`` (see the file for why)."""
    return config_path("dds", "dmp_impedance.xml")


def apply_dds_profile(env: MutableMapping[str, str] | None = None) -> MutableMapping[str, str]:
    """Point ``env`` (default: this process's ``os.environ``) at :func:`dds_profile_path` unless a
    profiles file is already chosen there (see :data:`DDS_PROFILE_VARS`); returns ``env``.

    Must run before the process creates its first DDS participant (``rclpy.init``): Fast DDS reads
    the file once. Child processes started with ``env`` inherit the choice.
    """
    env = os.environ if env is None else env
    if not any(v in env for v in DDS_PROFILE_VARS):
        path = dds_profile_path()
        if path.is_file():
            env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(path)
            env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(path)
    return env
