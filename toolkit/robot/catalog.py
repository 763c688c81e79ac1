"""The robots the toolkit knows by name: the bundled Fetch arm and example-robot-data models.

Each entry says where the URDF is, which joints are planned by default (the arm), which frame
is the end effector, and a home configuration of the planned joints. Every joint not planned
is locked (fingers, torso, head, wheels) at its neutral value unless ``locked`` says otherwise.
"""

from __future__ import annotations

import site
import sys
from dataclasses import dataclass, field
from pathlib import Path

DATA = Path(__file__).parent / "data"


@dataclass(frozen=True)
class RobotEntry:
    urdf: str  # "bundled:<file>" or a path relative to example-robot-data's robots/ folder
    joints: tuple[str, ...]
    ee_frame: str
    home: tuple[float, ...]
    locked: dict[str, float] = field(default_factory=dict)
    description: str = ""
    srdf: str = ""  # the SRDF beside the URDF in example-robot-data (its disabled collision pairs), if any


def _arm(prefix: str, n: int, suffix: str = "_joint", start: int = 1) -> tuple[str, ...]:
    return tuple(f"{prefix}{k}{suffix}" for k in range(start, start + n))


CATALOG: dict[str, RobotEntry] = {
    "fetch": RobotEntry(
        urdf="bundled:fetch.urdf",
        joints=("shoulder_pan_joint", "shoulder_lift_joint", "upperarm_roll_joint", "elbow_flex_joint",
                "forearm_roll_joint", "wrist_flex_joint", "wrist_roll_joint"),
        ee_frame="gripper_link",
        home=(0.0, -0.6, 1.2, 1.6, 0.0, 0.6, 0.0),  # arm folded to the left: gripper at (0.40, 0.53, 0.71)
        locked={"torso_lift_joint": 0.0},
        description="Fetch 7-DOF arm (bundled model), torso locked",
    ),
    "panda": RobotEntry(
        urdf="panda_description/urdf/panda.urdf",
        srdf="panda_description/srdf/panda.srdf",
        joints=_arm("panda_joint", 7, suffix=""),
        ee_frame="panda_hand_tcp",
        home=(0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
        description="Franka Emika Panda, fingers locked",
    ),
    "xarm7": RobotEntry(
        urdf="xarm_description/urdf/xarm7.urdf",
        srdf="xarm_description/srdf/xarm7.srdf",
        joints=_arm("joint", 7, suffix=""),
        ee_frame="link_eef",
        home=(0.0, 0.0, 0.0, 0.8, 0.0, 0.8, 0.0),
        description="UFactory xArm 7",
    ),
    "talos_arm": RobotEntry(
        urdf="talos_data/robots/talos_left_arm.urdf",
        srdf="talos_data/srdf/talos.srdf",
        joints=_arm("arm_left_", 6, start=2),
        ee_frame="gripper_left_base_link",
        home=(0.3, 0.0, -0.5, 0.0, 0.0, 0.0),
        description="TALOS left arm (its first joint is fixed in this URDF), gripper locked",
    ),
    "tiago": RobotEntry(
        urdf="tiago_description/robots/tiago.urdf",
        joints=_arm("arm_", 7),
        ee_frame="arm_tool_link",
        home=(0.2, -1.3, -0.2, 1.9, -1.57, 1.37, 0.0),
        description="TIAGo arm; torso, head, hand and wheels locked",
    ),
    "kinova": RobotEntry(
        urdf="kinova_description/robots/kinova.urdf",
        srdf="kinova_description/srdf/kinova.srdf",
        joints=_arm("j2s6s200_joint_", 6, suffix=""),
        ee_frame="j2s6s200_end_effector",
        home=(0.0, 2.9, 1.3, 4.2, 1.4, 0.0),
        description="Kinova Jaco2 6-DOF (joints 1, 4, 6 continuous)",
    ),
    "ur5": RobotEntry(
        urdf="ur_description/urdf/ur5_robot.urdf",
        srdf="ur_description/srdf/ur5.srdf",
        joints=("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint",
                "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"),
        ee_frame="tool0",
        home=(0.0, -1.57, 1.57, -1.57, -1.57, 0.0),
        description="Universal Robots UR5",
    ),
}


def example_robot_data_dir() -> Path:
    """The robots/ folder that the example-robot-data wheel installs under cmeel.prefix."""
    roots = list(sys.path) + site.getsitepackages() + [site.getusersitepackages()]
    for root in roots:
        candidate = Path(root) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(
        "example-robot-data is not installed (no cmeel.prefix/share/example-robot-data/robots on sys.path); "
        "install it with `pip install example-robot-data`")


def urdf_path(entry: RobotEntry) -> Path:
    if entry.urdf.startswith("bundled:"):
        return DATA / entry.urdf.split(":", 1)[1]
    return example_robot_data_dir() / entry.urdf
