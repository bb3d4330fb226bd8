"""The ROS 2 launch description of a setup of :data:`dmp_impedance.experiment.setups.SETUPS`.

``launch/<setup>.launch.py`` is one call of :func:`launch_description`: every launch argument of
the setup is declared (``DeclareLaunchArgument``), and an ``OpaqueFunction`` resolves the given
values through the table (:meth:`Setup.resolve`: parameter files from the installed
``share/dmp_impedance/config``, goal and object files, lockstep) into ``launch_ros`` ``Node``\\ s,
each in its SROS2 enclave (``ros_arguments=['--enclave', '/dmp_impedance/<node>']``; rcl uses it
when ``ROS_SECURITY_ENABLE=true``).
``launch`` and ``launch_ros`` come with a full ROS 2 install (not with the PyPI wheels), so they
are imported only when a launch file is run; the same node sets run without them as
``dmp-impedance up SETUP``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from dmp_impedance.experiment.setups import PACKAGE, SETUPS


def launch_description(setup_name: str) -> Any:
    """``LaunchDescription`` of ``SETUPS[setup_name]`` (see the module docstring)."""
    # a ROS install's packages, imported only when a launch file runs (see above)
    from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415
    from launch import LaunchDescription  # noqa: PLC0415
    from launch.actions import DeclareLaunchArgument, OpaqueFunction  # noqa: PLC0415
    from launch.substitutions import LaunchConfiguration  # noqa: PLC0415
    from launch_ros.actions import Node  # noqa: PLC0415

    setup = SETUPS[setup_name]

    def launch_nodes(context: Any) -> list[Any]:
        values = {a.name: LaunchConfiguration(a.name).perform(context) for a in setup.arguments}
        config_dir = Path(get_package_share_directory(PACKAGE)) / "config"
        return [Node(package=PACKAGE, executable=n.executable, name=n.name, namespace=n.namespace or None,
                     parameters=[n.parameters], ros_arguments=["--enclave", n.enclave], output="screen")
                for n in setup.resolve(values, config_dir)]

    return LaunchDescription([
        *(DeclareLaunchArgument(a.name, default_value=a.default, description=a.description, choices=a.choices)
          for a in setup.arguments),
        OpaqueFunction(function=launch_nodes),
    ])
