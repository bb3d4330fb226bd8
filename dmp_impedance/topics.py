"""Topic and frame names shared by every node (Baxter's names, as on the real robot).

Plain constants, no rclpy import, so that core modules, nodes, tests and the CLI agree.
"""

# --- Baxter (mimicked; see shared/reference/baxter.md) ---------------------------------
JOINT_STATES = "/robot/joint_states"
LEFT_JOINT_COMMAND = "/robot/limb/left/joint_command"
LEFT_COMMAND_TIMEOUT = "/robot/limb/left/joint_command_timeout"
LEFT_SPEED_RATIO = "/robot/limb/left/set_speed_ratio"
LEFT_ENDPOINT_POSE = "/robot/limb/left/endpoint_state/pose"
LEFT_ENDPOINT_TWIST = "/robot/limb/left/endpoint_state/twist"
LEFT_ENDPOINT_WRENCH = "/robot/limb/left/endpoint_state/wrench"
LEFT_GRAVITY_TORQUES = "/robot/limb/left/gravity_compensation_torques"
LEFT_SUPPRESS_GRAVITY = "/robot/limb/left/suppress_gravity_compensation"
SET_SUPER_ENABLE = "/robot/set_super_enable"
ROBOT_STATE = "/robot/state"
BASE_FRAME = "base"

LEFT_JOINT_NAMES = (
    "left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2",
)
RIGHT_JOINT_NAMES = (
    "right_s0", "right_s1", "right_e0", "right_e1", "right_w0", "right_w1", "right_w2",
)

# --- internal streams ------------------------------------------------------------------
EMG_RAW = "/emg/raw"
EMG_ENVELOPE = "/emg/envelope"
EMG_RAW_INFO = EMG_RAW + "/info"            # latched stream info (rate, channel names, pairs, units)
EMG_ENVELOPE_INFO = EMG_ENVELOPE + "/info"
STIFFNESS_INDICATOR = "/stiffness/indicator"
STIFFNESS_JOINT = "/stiffness/joint"
STIFFNESS_DIAGNOSTICS = "/stiffness/status"
PLAN_SETPOINT = "/dmp/setpoint"
PLAN_STIFFNESS = "/dmp/stiffness"
PLAN_STIFFNESS_INDICATOR = "/dmp/stiffness_indicator"
PLAN_STATUS = "/dmp/status"
PLAN_PROGRESS = "/dmp/progress"
BRIDGE_STATUS = "/impedance_bridge/status"
TASK_STATE = "/task/state"
CLOCK = "/clock"
LOCKSTEP_GRANT = "/lockstep/grant"     # prefix of /lockstep/grant/<node> (TimeReference; dmp_impedance.lockstep)
# --- fake_baxter extras (Baxter names) ---------------------------------------------------
JOINT_STATE_RATE = "/robot/joint_state_publish_rate"
LEFT_SUPPRESS_CUFF = "/robot/limb/left/suppress_cuff_interaction"
SET_SUPER_RESET = "/robot/set_super_reset"
SET_SUPER_STOP = "/robot/set_super_stop"
ROBOT_STATE_ENABLED = "/robot/state/enabled"
TASK_INFO = "/task/info"
ROBOT_MARKERS = "/robot/markers"       # visualization_msgs/MarkerArray: the arm view (frame base)
TASK_RESET = "/task/reset"
SIM_RESET = "/fake_baxter/reset"


def lockstep_grant(node: str) -> str:
    """The topic of ``node``'s lockstep grants: ``/lockstep/grant/<node>`` (one topic per peer, so
    that a node receives only the grants it waits for)."""
    return f"{LOCKSTEP_GRANT}/{node}"
