"""A rogue commander for the command-ownership tests: a plain rclpy node (its own process) that
publishes on the arm's command inputs as if it owned them.

``python -m dmp_impedance.testing.rogue --setpoint --joint-command --offset 0.3`` publishes, at
``--rate`` Hz, a setpoint (trajectory_msgs/JointTrajectory on /dmp/setpoint) and a position-mode
joint command (sensor_msgs/JointState on /robot/limb/left/joint_command), both ``--offset`` rad
away from ``--q`` (default Baxter's neutral pose), and a stiffness (JointState on /dmp/stiffness)
of ``--stiffness`` N m/rad with ``--stiffness-topic``. Prints ``publishing`` once it runs; stops
on SIGINT/SIGTERM.
"""
from __future__ import annotations

import argparse
import signal
import sys
import time


def main(argv: list[str] | None = None) -> None:
    import rclpy
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from dmp_impedance import topics
    from dmp_impedance.robot.baxter import NEUTRAL

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--name", default="rogue")
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--offset", type=float, default=0.3)
    ap.add_argument("--q", type=float, nargs=7, default=[float(x) for x in NEUTRAL])
    ap.add_argument("--setpoint", action="store_true")
    ap.add_argument("--joint-command", action="store_true")
    ap.add_argument("--stiffness", type=float, default=0.0, help="N m/rad (0: no stiffness published)")
    ap.add_argument("--stiffness-topic", default=topics.PLAN_STIFFNESS)
    a = ap.parse_args(argv)
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    running = [True]

    def stop(*_args: object) -> None:
        running[0] = False

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    node = rclpy.create_node(a.name)
    names = list(topics.LEFT_JOINT_NAMES)
    q = [v + a.offset for v in a.q]
    sp_pub = node.create_publisher(JointTrajectory, topics.PLAN_SETPOINT, 10) if a.setpoint else None
    cmd_pub = node.create_publisher(JointState, topics.LEFT_JOINT_COMMAND, 10) if a.joint_command else None
    k_pub = node.create_publisher(JointState, a.stiffness_topic, 10) if a.stiffness > 0 else None
    print("publishing", flush=True)
    period = 1.0 / a.rate
    nxt = time.monotonic()
    while running[0]:
        stamp = node.get_clock().now().to_msg()
        if sp_pub is not None:
            sp = JointTrajectory(joint_names=names,
                                 points=[JointTrajectoryPoint(positions=q, velocities=[0.0] * 7)])
            sp.header.stamp = stamp
            sp_pub.publish(sp)
        if cmd_pub is not None:
            cmd = JointState(name=names, position=q)
            cmd.header.stamp = stamp
            cmd_pub.publish(cmd)
        if k_pub is not None:
            k = JointState(name=names, position=[a.stiffness] * 7)
            k.header.stamp = stamp
            k_pub.publish(k)
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))
    node.destroy_node()
    rclpy.try_shutdown()
    sys.exit(0)


if __name__ == "__main__":
    main()
