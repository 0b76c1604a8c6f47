"""MAVLink numbers (common.xml) and the field limits ArduSub reads, so that only
``bridge.link.MavlinkLink`` imports pymavlink."""

from __future__ import annotations

from typing import Final

__all__ = [
    "MANUAL_CONTROL_LIMITS",
    "MAV_AUTOPILOT_INVALID",
    "MAV_CMD_COMPONENT_ARM_DISARM",
    "MAV_CMD_DO_SET_MODE",
    "MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES",
    "MAV_CMD_REQUEST_MESSAGE",
    "MAV_CMD_SET_MESSAGE_INTERVAL",
    "MAV_FRAME_BODY_FRD",
    "MAV_FRAME_LOCAL_NED",
    "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED",
    "MAV_MODE_FLAG_SAFETY_ARMED",
    "MAV_RESULT_ACCEPTED",
    "MAV_RESULT_IN_PROGRESS",
    "MAV_RESULT_NAMES",
    "MAV_STATE_ACTIVE",
    "MAV_TYPE_GCS",
    "MC_EXTENSIONS_ST",
    "MSG_ID_ATTITUDE_QUATERNION",
    "MSG_ID_AUTOPILOT_VERSION",
    "MSG_ID_LOCAL_POSITION_NED",
    "MSG_ID_ODOMETRY",
    "RC_CHANNELS",
    "RC_IGNORE",
]

MAV_TYPE_GCS: Final = 6
MAV_AUTOPILOT_INVALID: Final = 8
MAV_STATE_ACTIVE: Final = 4
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: Final = 1
MAV_MODE_FLAG_SAFETY_ARMED: Final = 128
MAV_CMD_DO_SET_MODE: Final = 176
MAV_CMD_COMPONENT_ARM_DISARM: Final = 400
MAV_CMD_SET_MESSAGE_INTERVAL: Final = 511
MAV_CMD_REQUEST_MESSAGE: Final = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Final = 520
MSG_ID_AUTOPILOT_VERSION: Final = 148
MAV_RESULT_ACCEPTED: Final = 0
MAV_RESULT_IN_PROGRESS: Final = 5
MAV_RESULT_NAMES: Final = {
    0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
    5: "IN_PROGRESS", 6: "CANCELLED",
}  # fmt: skip
MSG_ID_ATTITUDE_QUATERNION: Final = 31
MSG_ID_LOCAL_POSITION_NED: Final = 32
MSG_ID_ODOMETRY: Final = 331
MAV_FRAME_LOCAL_NED: Final = 1
MAV_FRAME_BODY_FRD: Final = 12

RC_IGNORE: Final = 65535
"""RC_CHANNELS_OVERRIDE value that leaves a channel alone (UINT16_MAX, every channel)."""
RC_CHANNELS: Final = 18
MANUAL_CONTROL_LIMITS: Final = {"x": (-1000, 1000), "y": (-1000, 1000), "z": (0, 1000),
                                "r": (-1000, 1000), "s": (-1000, 1000), "t": (-1000, 1000),
                                "extensions": (0, 3)}  # fmt: skip
"""MANUAL_CONTROL fields as ArduSub reads them (z: 500 is neutral throttle; s, t pitch and roll
in us from 4.6 on, flagged by enabled_extensions bits 0 and 1)."""
MC_EXTENSIONS_ST: Final = 3
