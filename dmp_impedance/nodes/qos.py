"""The package's QoS profiles (the full table with the reasons is docs/QOS.md).

Publishers of data streams offer
:data:`STREAM_QOS` (reliable: a recorder gets every sample); subscribers on the control path take
:data:`SENSOR_QOS` (best-effort: only the newest sample matters, and a lost one must not hold
later ones back). A reliable publisher serves best-effort and reliable subscribers alike; the
reverse (a reliable subscriber to a best-effort publisher) never matches, so no publisher of the
package offers best-effort.
"""
from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)


def _keep_last(depth: int, reliability: ReliabilityPolicy, durability: DurabilityPolicy) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability,
                      durability=durability)


#: Publishers of data streams (joint states, EMG chunks, setpoints, stiffness) and subscribers that
#: must not lose samples (recorder, estimator): reliable, volatile, keep-last 50.
STREAM_QOS = _keep_last(50, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
#: Commands where only the newest matters (joint commands, torque): reliable, depth 1.
COMMAND_QOS = _keep_last(1, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
#: Sensor data where only the newest sample matters (the control path's inputs): best-effort,
#: volatile, keep-last 5 (rclpy's ``qos_profile_sensor_data``). A lost sample is simply replaced by
#: the next one; a reliable reader would hold every later sample back until the lost one is repaired.
SENSOR_QOS = _keep_last(5, ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)
#: Latched configuration/status (robot state, timeouts): reliable, transient local, depth 1.
LATCHED_QOS = _keep_last(1, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)

#: Every link of the lockstep protocol (ticks, the data peers act on, grants; see
#: :mod:`dmp_impedance.lockstep`): reliable, transient local, keep-last 1000. A peer that matches
#: late still gets the tick and the data it must answer (no deadlock at start-up), and no message
#: of a step can be lost. Volatile subscribers (a recorder, a monitor) match these publishers too.
#: The depth bounds what a reliable reader may lag behind: a keep-last writer drops its oldest
#: unacknowledged sample when its history is full (measured: a recorder 0.5 s behind a 1 kHz
#: stream lost 159 joint states with depth 100), so it must exceed every observer's lookahead
#: times the fastest stream: 1000 = 5 x (0.2 s x 1 kHz).
LOCKSTEP_QOS = _keep_last(1000, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
#: /lockstep/grant: the newest grant of each peer is what counts (late joiners get it)
GRANT_QOS = _keep_last(1, ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)
