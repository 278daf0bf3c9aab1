"""Grasp execution on a Rokae SR3: protocols, the simulated arm, the xCore SDK adapter, grippers.

=====================  ============================================================================
protocols              ``Robot`` / ``Gripper`` protocols, ``GripResult``, the error types
execute                ``plan_grasp``, ``plan_first``, ``execute_grasp``: checks, then pre-grasp, approach, close, lift
sr3                    SR3 kinematic numbers, FK, limit-respecting IK, primitive URDF
gripper_geometry       the 120 mm two-finger gripper's dimensions
sim                    ``SimSR3`` + ``SimGripper`` in PyBullet (shares a client with a scene)
xcore                  ``XCoreRobot`` over ``xCoreSDK_python`` (lazy import), ``XPanelModbus``
xcore_sim              a simulated xCore controller with the SDK's API surface
modbus / grippers      Modbus-RTU framing, DH-style register map; ``DHGripper``, ``DigitalIOGripper``
=====================  ============================================================================

Names are imported lazily; nothing imports pybullet until a simulated arm is built.
"""

from importlib import import_module

_EXPORTS = {
    "ExecuteConfig": "execute", "ExecutionResult": "execute", "GraspPlan": "execute", "GraspRefused": "execute",
    "Workspace": "execute", "execute_grasp": "execute", "plan_first": "execute",
    "plan_grasp": "execute",
    "WHEELTEC_120": "gripper_geometry", "GripperGeometry": "gripper_geometry",
    "Gripper": "protocols", "GripperError": "protocols", "GripResult": "protocols", "MotionError": "protocols",
    "Robot": "protocols", "RobotConnectionError": "protocols", "RobotError": "protocols",
    "SafetyStopError": "protocols", "UnreachableError": "protocols",
    "SimGripper": "sim", "SimSR3": "sim",
}


def __getattr__(name: str):
    # Lazy, so that registering the CLI (which imports this package) stays cheap.
    if name in _EXPORTS:
        return getattr(import_module(f"pipeline.robot.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'pipeline.robot' has no attribute {name!r}")


__all__ = [
    "WHEELTEC_120",
    "ExecuteConfig",
    "ExecutionResult",
    "GraspPlan",
    "GraspRefused",
    "GripResult",
    "Gripper",
    "GripperError",
    "GripperGeometry",
    "MotionError",
    "Robot",
    "RobotConnectionError",
    "RobotError",
    "SafetyStopError",
    "SimGripper",
    "SimSR3",
    "UnreachableError",
    "Workspace",
    "execute_grasp",
    "plan_first",
    "plan_grasp",
]
