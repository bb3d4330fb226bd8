"""Locating the package's installed data (parameter files under ``share/dmp_impedance``).

On a ROS 2 install (colcon build + ``source install/setup.bash``) the data lives in the ament
index share directory. In the README's virtual environment the package is installed in editable
mode, which installs no data files, so the source tree's ``config/`` is used instead.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, MutableMapping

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


def dds_profile_path(lockstep: bool = False) -> Path:
    """The package's Fast DDS profile, ``config/dds/dmp_impedance.xml`` (see the file for why), or
    with ``lockstep`` the one of a lockstep run's processes, ``config/dds/dmp_impedance_lockstep.xml``
    (the same with a 50 ms writer heartbeat; see that file)."""
    return config_path("dds", "dmp_impedance_lockstep.xml" if lockstep else "dmp_impedance.xml")


def users_dds_profile_chosen(env: Mapping[str, str]) -> bool:
    """Whether ``env`` names a profiles file of the user's: a variable of :data:`DDS_PROFILE_VARS`
    set to anything but one of the package's two profiles (even to "")."""
    ours = (None, str(dds_profile_path(False)), str(dds_profile_path(True)))
    return any(env.get(v) not in ours for v in DDS_PROFILE_VARS)


def apply_dds_profile(env: MutableMapping[str, str] | None = None, lockstep: bool = False) -> MutableMapping[str, str]:
    """Point ``env`` (default: this process's ``os.environ``) at :func:`dds_profile_path` (``lockstep``:
    the lockstep profile) unless a profiles file of the user's is chosen there (see
    :data:`DDS_PROFILE_VARS`: a variable set to anything but one of the package's two profiles,
    even to ""); returns ``env``. A variable naming one of the package's profiles (set by this
    function in a parent process, e.g. the demo's or a test's) is the package's choice, not the
    user's: ``lockstep`` replaces it.

    Must run before the process creates its first DDS participant (``rclpy.init``): Fast DDS reads
    the file once. Child processes started with ``env`` inherit the choice.
    """
    env = os.environ if env is None else env
    users = users_dds_profile_chosen(env)
    chosen = any(v in env for v in DDS_PROFILE_VARS)   # by the user or the package
    path = dds_profile_path(lockstep)
    if not users and (lockstep or not chosen) and path.is_file():
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(path)
        env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(path)
    return env
