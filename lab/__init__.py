"""pneumatic-lab: model, control and diagnosis of the Bobrow & McDonell pneumatic 3R arm."""

from pathlib import Path

__version__ = "0.1.0"

#: Folder holding the URDF and the actuator parameters of the arm.
ROBOT_DESCRIPTION_DIR = Path(__file__).resolve().parent.parent / "robot_description"
