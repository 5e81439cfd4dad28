"""The programs the emulated controller runs when a client uploads URScript.

``ur_rtde``'s ``RTDEControlInterface`` uploads its control script
(``def rtde_control(): ... end``) to a script port; the controller then runs
it. :class:`RTDEControlProgram` plays the part of that script, command for
command, with its register protocol:

- handshake on ``output_int_register_0`` (plus the register offset the client
  injects, 0 or 24): 1 = ready for a command, 2 = done with it. The client
  writes a command id to ``input_int_register_0``, waits for 2, then writes 0
  (no command), after which the script signals 1 again.
- arguments in ``input_double_register_0..``, ``input_int_register_1``
  (``async``); results in ``output_double_register_0..5`` and
  ``output_int_register_1``; the progress of asynchronous operations in
  ``output_int_register_2`` (operation id in bits 24-30, change count in bits
  16-23, bit 15 set while running).
- command ids: 1 movej, 2 movej_ik, 3 movel, 4 movel_fk, 29 set_tcp,
  30 get_inverse_kin (with qnear), 31 protective_stop, 33 stopl, 34 stopj,
  40 get_tcp_offset, 43/44 get_forward_kin, 46 get_inverse_kin (default), 47 is_steady,
  58 get_actual_tool_flange_pose, 60/61 get_inverse_kin_has_solution,
  255 stop script. Any other id is a runtime error of the program (the
  emulator does not pretend to have executed it).

Data packages are decoded by the recipe they name; one whose size does not
match that recipe is ignored (``ur_rtde`` 1.6.5 sends
``getForwardKinematics(q, tcp_offset)``'s twelve values with a six-value
recipe, and without a TCP offset the script reads stale registers for it: a
driver should not rely on that call).

A failing ``get_inverse_kin`` or an infeasible ``movel`` is a runtime error,
as on the real controller: the program stops, ``runtime_state`` goes to
STOPPED and the client's command returns false. Any other program is
accepted, logged and ends at once (the emulator does not interpret URScript).
"""

from __future__ import annotations

import re
import threading
import time
from typing import Any

import numpy as np

from sim_backend.ur_emulator.controller import Controller, Motion, ProgramError
from solver.poses import matrix_to_pose, pose_to_matrix

SCRIPT_PERIOD_S = 0.002
"""One ``sync()`` of the script's main loop (500 Hz)."""

REALTIME_COMMANDS = frozenset({6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})
"""Commands the script processes and answers 'ready' to without the done handshake."""

MOVES = {1: ("movej", "q"), 2: ("movej_ik", "pose"), 3: ("movel", "pose"), 4: ("movel_fk", "q")}
"""Motion commands: name, and what their six input doubles are (then speed, acceleration)."""

READY, DONE = 1, 2
_OFFSET = re.compile(r"reg_offset_int\s*=\s*(?:#[^\n]*\n)?\s*(\d+)")
_PROGRAM = re.compile(r"^def\s+(\w+)\s*\(\s*\)\s*:\s*$", re.MULTILINE)


class ProgramKilledError(Exception):
    """The program was stopped from outside (dashboard, safety, a new upload)."""


def program_for_script(controller: Controller, text: str) -> RTDEControlProgram | OtherProgram:
    """The program a complete uploaded script stands for."""
    m = _PROGRAM.search(text)
    name = m.group(1) if m else "<unnamed>"
    if name == "rtde_control" or "RTDE Control Script" in text:
        off = _OFFSET.search(text)
        return RTDEControlProgram(controller, int(off.group(1)) if off else 0, name)
    return OtherProgram(controller, name)


class OtherProgram:
    """A script the emulator does not interpret: it runs for one cycle and ends."""

    def __init__(self, controller: Controller, name: str) -> None:
        self.controller, self.name = controller, name
        self._alive = False

    def start(self) -> None:
        self._alive = True
        self.controller.log("program_not_interpreted", name=self.name)
        threading.Timer(SCRIPT_PERIOD_S, self._end).start()

    def _end(self) -> None:
        self._alive = False
        self.controller.program_ended(self, "ended (not interpreted by the emulator)")

    def kill(self, reason: str) -> None:
        self._alive = False

    def is_alive(self) -> bool:
        return self._alive


class RTDEControlProgram:
    """``ur_rtde``'s control script, played by the emulator (see the module docstring)."""

    def __init__(self, controller: Controller, register_offset: int, name: str) -> None:
        self.ctl = controller
        self.off = register_offset
        self.name = name
        self._killed = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"program {name}", daemon=True)
        self.async_wr_count = 0
        self.async_op_id = 0
        self.async_motion: Motion | None = None
        self.stop_motion: Motion | None = None

    # ------------------------------------------------------------ lifecycle

    def start(self) -> None:
        self._thread.start()

    def kill(self, reason: str) -> None:
        self._killed.set()

    def is_alive(self) -> bool:
        return self._thread.is_alive() and not self._killed.is_set()

    def _run(self) -> None:
        reason = "ended"
        try:
            self._main_loop()
        except ProgramKilledError as exc:
            reason = f"killed: {exc}"
        except ProgramError as exc:
            reason = f"runtime error: {exc}"
            self.ctl.log("runtime_error", program=self.name, message=str(exc))
        finally:
            self.ctl.program_ended(self, reason)

    # ------------------------------------------------------------ registers

    def in_int(self, i: int) -> int:
        return self.ctl.in_int[i + self.off]

    def in_double(self, i: int, n: int = 1) -> list[float]:
        with self.ctl.lock:
            return [self.ctl.in_double[i + self.off + k] for k in range(n)]

    def out_int(self, i: int, value: int) -> None:
        with self.ctl.lock:
            self.ctl.out_int[i + self.off] = int(np.int32(value))

    def out_doubles(self, i: int, values: list[float] | np.ndarray) -> None:
        with self.ctl.lock:
            for k, v in enumerate(values):
                self.ctl.out_double[i + self.off + k] = float(v)

    def write_async_progress(self, value: int) -> None:
        """The script's ``write_async_progress_register``: value 0 starts, -1 ends."""
        self.async_wr_count = 0 if self.async_wr_count >= 127 else self.async_wr_count + 1
        if value == 0:
            self.async_op_id = 0 if self.async_op_id >= 127 else self.async_op_id + 1
        reg = self.async_wr_count * 65536 + self.async_op_id * 16777216
        if value >= 0:
            reg += min(value, 32767) + 32768
        self.out_int(2, reg)

    # ------------------------------------------------------------ main loop

    def _sync(self, next_time: float) -> float:
        if self._killed.is_set():
            raise ProgramKilledError("stopped")
        delay = next_time - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        return max(next_time + SCRIPT_PERIOD_S, time.monotonic())

    def _main_loop(self) -> None:
        self.ctl.log("textmsg", message="RTDE Control Script Loaded (emulated)")
        self.write_async_progress(-1)
        self.out_int(0, READY)
        executing = False
        keep_running = True
        next_time = time.monotonic()
        while keep_running:
            self._reap_async()
            cmd = self.in_int(0)
            if cmd in REALTIME_COMMANDS:
                keep_running = self.process(cmd)
                self.out_int(0, READY)
            elif cmd == 0:
                executing = False
                self.out_int(0, READY)
            elif not executing:
                keep_running = self.process(cmd)
                executing = True
            next_time = self._sync(next_time)

    def _reap_async(self) -> None:
        """The async move (or stop) 'thread' ends when its motion does."""
        for attr in ("async_motion", "stop_motion"):
            motion = getattr(self, attr)
            if motion is not None and motion.finished:
                setattr(self, attr, None)
                self.write_async_progress(-1)

    def _stop_async_move(self) -> None:
        if self.async_motion is not None:
            self.async_motion = None
            self.write_async_progress(-1)

    def _wait(self, motion: Motion) -> None:
        while not motion.finished:
            if self._killed.is_set():
                raise ProgramKilledError("stopped during a motion")
            time.sleep(SCRIPT_PERIOD_S)

    def _move(self, motion: Motion, asynchronous: bool) -> None:
        self._stop_async_move()
        self.ctl.start_motion(motion)
        if asynchronous:
            self.async_motion = motion
            self.write_async_progress(0)
        else:
            self._wait(motion)

    def _ik(self, pose: list[float], q_near: list[float] | None, what: str) -> np.ndarray:
        q = self.ctl.ik(pose, None if q_near is None else np.asarray(q_near))
        if q is None:
            raise ProgramError(f"{what}: inverse kinematics failed, no solution for {pose}")
        return q

    # ------------------------------------------------------------ commands

    def process(self, cmd: int) -> bool:
        """Execute command ``cmd``; False ends the program (stop script)."""
        a = self.in_double
        asynchronous = self.in_int(1) == 1
        if cmd in MOVES:
            name, arg = MOVES[cmd]
            target, v, acc = a(0, 6), a(6)[0], a(7)[0]
            details = {arg: target, "v": v, "a": acc, "asynchronous": asynchronous}
            self.ctl.log_command(cmd, name, **details)
            if cmd == 2:  # movej to the IK solution of a pose
                target = self._ik(target, None, name).tolist()
            elif cmd == 4:  # movel to the pose of joints
                target = matrix_to_pose(self.ctl.fk(np.asarray(target)))
            plan = self.ctl.plan_joint if cmd in (1, 2) else self.ctl.plan_linear
            self._move(plan(target, v, acc), asynchronous)
        elif cmd == 29:
            pose = a(0, 6)
            self.ctl.log_command(cmd, "set_tcp", pose=pose)
            with self.ctl.lock:
                self.ctl.T_flange_tcp = pose_to_matrix(pose)
        elif cmd in (30, 46):
            pose = a(0, 6)
            q_near = a(6, 6) if cmd == 30 else None
            self.ctl.log_command(cmd, "get_inverse_kin", pose=pose, qnear=q_near)
            self.out_doubles(0, self._ik(pose, q_near, "get_inverse_kin"))
        elif cmd in (60, 61):
            pose = a(0, 6)
            q_near = a(6, 6) if cmd == 61 else None
            self.ctl.log_command(cmd, "get_inverse_kin_has_solution", pose=pose, qnear=q_near)
            q = self.ctl.ik(pose, None if q_near is None else np.asarray(q_near))
            self.out_int(1, 0 if q is None else 1)
        elif cmd == 31:
            self.ctl.log_command(cmd, "protective_stop")
            self.ctl.protective_stop("protective_stop() called by the program")
            raise ProgramKilledError("protective stop")
        elif cmd in (33, 34):
            self._stop(cmd, a(0)[0], asynchronous)
        elif cmd == 40:
            self.ctl.log_command(cmd, "get_tcp_offset")
            with self.ctl.lock:
                self.out_doubles(0, matrix_to_pose(self.ctl.T_flange_tcp))
        elif cmd in (43, 44):
            self.ctl.log_command(cmd, "get_forward_kin")
            if cmd == 43:
                with self.ctl.lock:
                    T = self.ctl.actual_T.copy()
            else:
                T = self.ctl.fk(np.asarray(a(0, 6)))
                T = T @ np.linalg.inv(self.ctl.T_flange_tcp) @ pose_to_matrix(a(6, 6))
            self.out_doubles(0, matrix_to_pose(T))
        elif cmd == 47:
            self.ctl.log_command(cmd, "is_steady")
            self.out_int(1, 1 if self.ctl.is_steady() else 0)
        elif cmd == 58:
            self.ctl.log_command(cmd, "get_actual_tool_flange_pose")
            with self.ctl.lock:
                T = self.ctl.actual_T @ np.linalg.inv(self.ctl.T_flange_tcp)
            self.out_doubles(0, matrix_to_pose(T))
        elif cmd == 255:
            self.ctl.log_command(cmd, "stop_script")
            return False
        else:
            self.ctl.log_command(cmd, "not_emulated")
            raise ProgramError(f"command {cmd} is not emulated")
        if cmd not in REALTIME_COMMANDS:
            self.out_int(0, DONE)
        return True

    def _stop(self, cmd: int, deceleration: float, asynchronous: bool) -> None:
        name = "stopl" if cmd == 33 else "stopj"
        details: dict[str, Any] = {"a": deceleration, "asynchronous": asynchronous}
        self.ctl.log_command(cmd, name, **details)
        if self.stop_motion is not None:
            self.stop_motion = None
            self.write_async_progress(-1)
        self._stop_async_move()
        motion = self.ctl.brake(deceleration, name)
        if motion is None:
            return
        if asynchronous:
            self.stop_motion = motion
            self.write_async_progress(0)
        else:
            self._wait(motion)
