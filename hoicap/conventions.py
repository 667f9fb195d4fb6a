"""Conventions shared by every stage (see docs/formats.md).

* lengths in metres; OpenCV camera axes (x right, y down, z forward);
* poses named by direction: ``cam_from_world`` maps world points into the camera,
  4x4 homogeneous, float64;
* timestamps int64 nanoseconds; images RGB uint8;
* labels uint8: 0 background / unused, 1 left hand, 2 right hand, 3.. objects.
"""

from __future__ import annotations

LABEL_BACKGROUND = 0
LABEL_LEFT_HAND = 1
LABEL_RIGHT_HAND = 2
FIRST_OBJECT_LABEL = 3
HAND_LABELS = {LABEL_LEFT_HAND: "left_hand", LABEL_RIGHT_HAND: "right_hand"}

#: Points per frame of an HVG-3D condition (the VecSetX encoder's input size).
CONDITION_POINTS = 8192
#: Default per-frame cap before farthest point sampling (HVG-3D scanner).
MAX_POINTS_PER_FRAME = 50_000
#: Default confidence threshold; every depth source emits confidence in [0, 1].
CONFIDENCE_THRESHOLD = 0.5

#: The 21 hand joints, in MediaPipe / OpenPose order: wrist, then 4 joints per finger
#: from the palm outwards (CMC/MCP, MCP/PIP, IP/DIP, tip).
HAND_JOINT_NAMES = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip",
)
#: Parent of each joint in :data:`HAND_JOINT_NAMES` (-1 for the wrist); the skeleton's bones.
HAND_JOINT_PARENTS = (-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19)
