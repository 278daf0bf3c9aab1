"""The two-finger gripper's dimensions, shared by the simulated SR3 and the candidate collision checks.

Tool frame (z = approach, y = closing, x = y × z), origin between the fingertips::

        flange (z = 0)
        ┌──────────────┐  palm: palm_thickness along z, palm_width along y, palm_depth along x
        └─┬──────────┬─┘  z = palm_thickness
          │          │    fingers: finger_length along z, finger_thickness along y,
          │ ← width →│             finger_height along x
          └          ┘    z = tcp_offset = palm_thickness + finger_length (the TCP)

In GraspNet's grasp frame the tool z is the grasp x (approach), tool y the grasp y, tool x = −grasp z.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GripperGeometry:
    """Parallel-jaw gripper, metres, kilograms, newtons."""

    max_width: float = 0.12
    finger_length: float = 0.055
    finger_thickness: float = 0.012
    finger_height: float = 0.022
    palm_thickness: float = 0.04
    palm_width: float = 0.16
    palm_depth: float = 0.06
    palm_mass: float = 0.45
    finger_mass: float = 0.04
    max_force: float = 60.0
    # Below this opening after closing, the fingers have met: nothing is held.
    closed_width: float = 0.004

    @property
    def tcp_offset(self) -> float:
        """Flange → fingertip centre along the flange z (m)."""
        return self.palm_thickness + self.finger_length


# The paper's WHEELTEC two-finger gripper: 120 mm opening; the rest is a plausible stand-in.
WHEELTEC_120 = GripperGeometry()
