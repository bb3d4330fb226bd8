"""A node's close waits until its reliable subscribers have every sample
(:meth:`dmp_impedance.nodes.params.ParamNode.wait_for_acks`): the end of a lockstep trial's bag.

The subscriber is the bag recorder, frozen (SIGSTOP) while the publisher sends a burst and starts
to close: nothing of the burst is acknowledged yet, and most of it cannot even be delivered (the
shared-memory port of a stopped reader fills up; what does not fit waits in the writer's history
for a repair). A publisher that went away now would take those samples with it. Its close waits
instead; the recorder, resumed, gets the repairs and its bag holds the whole burst.
"""
from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

from dmp_impedance.testing.processes import executable, start_process, stop_process

N = 900   # samples of the burst: within the writer's history (1000, LOCKSTEP_QOS), beyond a port's queue

WRITER = f"""
import sys, time
import rclpy
from std_msgs.msg import Int32
from dmp_impedance.nodes.params import ParamNode
from dmp_impedance.nodes.qos import LOCKSTEP_QOS
from dmp_impedance.resources import apply_dds_profile

class Burst(ParamNode):
    NODE_NAME = "burst"
    PARAMS = []

apply_dds_profile()
rclpy.init()
node = Burst()
pub = node.create_publisher(Int32, "/burst", LOCKSTEP_QOS)
while pub.get_subscription_count() < 1:
    time.sleep(0.01)
print("matched", flush=True)
sys.stdin.readline()
for i in range({N}):
    pub.publish(Int32(data=i))
print("closing", flush=True)
late = node.wait_for_acks(60.0)
print("late", late, flush=True)
node.destroy_node()
rclpy.shutdown()
"""


def _line(proc: subprocess.Popen) -> str:
    assert proc.stdout is not None
    return proc.stdout.readline().strip()


def test_close_waits_until_a_frozen_recorder_has_every_sample(ros_env: dict, tmp_path: Path) -> None:
    from dmp_impedance.bags.reader import read_messages

    bag = tmp_path / "bag"
    recorder = start_process([executable("bag_recorder"), "--ros-args", "-p", f"output:={bag}",
                              "-p", "topics:=[/burst]", "-p", "discovery_period:=0.1"],
                             ros_env, tmp_path / "recorder.log")
    writer = subprocess.Popen([sys.executable, "-c", WRITER], env=ros_env, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stopped = False
    try:
        assert _line(writer) == "matched"
        recorder.send_signal(signal.SIGSTOP)
        stopped = True
        assert writer.stdin is not None
        writer.stdin.write("go\n")
        writer.stdin.flush()
        assert _line(writer) == "closing"
        assert writer.poll() is None   # waiting for the frozen recorder's acknowledgements
        recorder.send_signal(signal.SIGCONT)
        stopped = False
        assert _line(writer) == "late []"
        assert writer.wait(timeout=30) == 0
    finally:
        if stopped:
            recorder.send_signal(signal.SIGCONT)
        if writer.poll() is None:
            writer.kill()
            writer.wait()
        assert stop_process(recorder) == 0, (tmp_path / "recorder.log").read_text()
    values = [int.from_bytes(data[4:8], "little") for _, _, _, data in read_messages(bag, ["/burst"])]
    assert sorted(values) == list(range(N))
