"""A Universal Robots e-series arm over ``ur_rtde``: :class:`URArm` implements
:class:`drivers.interfaces.Arm` (selected by ``ur://HOST``, :func:`open_ur_arm`).

Safety contract (every module of this package keeps it):

- Refuse, never clamp: every motion is checked before it is sent (finite
  pose inside the workspace box, speed and acceleration within
  :class:`MotionLimits` (:meth:`~planner.limits.MotionLimits.motion_problem`),
  target reachable by the controller's IK; for ``moveJ`` the whole joint
  path inside the box, by the model's kinematics and the controller's TCP
  offset) and refused with a :class:`MotionError`
  naming the cause (:mod:`drivers.ur.checks`); nothing moves.
- Latch after a fault: during a motion a protective stop, an emergency stop,
  a lost connection, a frozen data stream, a stopped control program or a
  timeout ends it with a :class:`MotionError` naming the cause, after which
  the arm is *latched*: no further motion is ever sent by this object
  (:mod:`drivers.ur.arm`; what the controller's codes mean is
  :mod:`drivers.ur.codes`).
- A stop is never lost: :meth:`URArm.stop` latches the request before it
  does anything else; the move it lands in (during its checks, before the
  ``moveL`` is sent, or during the motion) or else the next move answers it
  and sends no motion (:class:`drivers.interfaces.StopLatch`).
- One owner per robot: an OS-level lock (``flock``) on a file per host
  refuses a second ``URArm`` on the same robot, in any process or thread; the
  file is in a directory of the user's own (0700), opened without following
  links (:mod:`drivers.ur.lock`).
- A timeout around every blocking call: ``ur_rtde`` calls that wait on the
  controller run in a worker thread with a timeout (the library itself would
  wait up to 300 s on a dead link). Its constructors hold the GIL while they
  wait, so before calling them the driver probes the RTDE port itself with a
  socket timeout (:mod:`drivers.ur.link`).

The parts:

- :mod:`drivers.ur.link`: the RTDE link. ``RTDEReceiveInterface`` streams the
  actual TCP pose, joints, TCP speed, robot mode, safety status and runtime
  state; ``RTDEControlInterface`` sends ``moveL``/``moveJ`` (asynchronously,
  so the driver watches the arm while it moves), ``stopL``, ``stopScript``,
  ``getInverseKinematics`` (reachability) and ``getTCPOffset``;
  ``DashboardClient`` checks the robot mode and safety status before
  connecting and stops the program when the RTDE link cannot be trusted.
  Every command sent is logged (:attr:`URArm.log`, the
  ``motioncal.drivers.ur`` logger, and optionally a JSON-lines file:
  :mod:`drivers.ur.command_log`).
- :mod:`drivers.ur.arm`: the arm. After a move it waits until the arm is
  steady (actual TCP speed below :data:`~drivers.ur.arm.SETTLE_LINEAR_SPEED` /
  :data:`~drivers.ur.arm.SETTLE_ANGULAR_SPEED` for
  :data:`~drivers.ur.arm.SETTLE_HOLD_S`) and checks the pose actually reached
  against the target; :meth:`URArm.actual_tcp_pose` reports the controller's
  actual pose.
- :mod:`drivers.ur.lock`: the host lock. :mod:`drivers.ur.codes`: robot
  modes, safety modes and bits, runtime states, and :class:`ArmBusyError`.

Frames: poses are ``T_base_tcp`` in UR's ``[x, y, z, rx, ry, rz]`` form, the
TCP as configured on the controller (the flange when no TCP offset is set).
"""

from drivers.ur.arm import URArm, open_ur_arm
from drivers.ur.checks import pose_distance
from drivers.ur.codes import ArmBusyError
from drivers.ur.link import probe_controller
from drivers.ur.lock import HostLock

__all__ = ["ArmBusyError", "HostLock", "URArm", "open_ur_arm", "pose_distance", "probe_controller"]
