"""The order of the planned views: short travel, every straight-line move feasible.

Every move's time is estimated from the speed caps (:func:`travel_costs`); the
shortest open path from the start (nearest neighbour, then 2-opt,
:func:`shortest_open_path`) is taken if its moves are feasible, repaired a few
times otherwise, and settled by a depth-first search over feasible moves
(:func:`feasible_open_path`). A move is feasible when the straight line in
Cartesian space stays within the joint limits and ends on the joints reached
continuously from the start's (:class:`Moves`).

Frames: poses ``T_base_tcp`` ``(n, 4, 4)``, the start first.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from planner import margins as mg
from planner.kinematics import (
    ROTATION_LEVER_ARM_M,
    URModel,
    linear_path,
    motion_duration,
    start_branch_joints,
)
from planner.limits import MotionLimits
from planner.request import Setup


def travel_costs(T_base_tcp: np.ndarray, limits: MotionLimits) -> np.ndarray:
    """Estimated time (s) of the straight move between every two poses ``(n, n)``."""
    n = len(T_base_tcp)
    cost = np.zeros((n, n))
    for a, b in itertools.permutations(range(n), 2):
        dp = float(np.linalg.norm(T_base_tcp[a, :3, 3] - T_base_tcp[b, :3, 3]))
        dr = Rotation.from_matrix(T_base_tcp[a, :3, :3].T @ T_base_tcp[b, :3, :3]).magnitude()
        cost[a, b] = motion_duration(
            max(dp, dr * ROTATION_LEVER_ARM_M), limits.max_speed, limits.max_acceleration
        )
    return cost


@dataclass
class Moves:
    """The straight moves between the poses of one design, each checked once, lazily.

    Every pose has one joint position, the one reached continuously from the start's
    (:func:`start_branch_joints`), and a move counts as feasible only when its path
    ends there: whether a move is feasible then does not depend on the moves before
    it, so an order can be searched for move by move.
    """

    model: URModel
    T_base_tcp: np.ndarray
    joints: list[np.ndarray | None]
    failures: dict[tuple[int, int], str | None] = field(default_factory=dict)

    @classmethod
    def of(cls, T_base_tcp: np.ndarray, model: URModel, q_start: np.ndarray) -> Moves:
        joints = [q_start] + [start_branch_joints(model, T, q_start) for T in T_base_tcp[1:]]
        return cls(model, T_base_tcp, joints)

    def failure(self, a: int, b: int) -> str | None:
        """Why the straight move from pose ``a`` to pose ``b`` is infeasible (None: it is not)."""
        if (a, b) not in self.failures:
            q_a, q_b = self.joints[a], self.joints[b]
            if q_a is None or q_b is None:
                reason = "an end is not reached continuously from the start's joints"
            else:
                path = linear_path(self.model, self.T_base_tcp[a], q_a, self.T_base_tcp[b])
                if not path.feasible:
                    reason = path.failure
                elif np.max(np.abs(path.joints[-1] - q_b)) > mg.MOVE_END_TOLERANCE_RAD:
                    reason = "it ends on joints other than those reached from the start"
                else:
                    reason = None
            self.failures[(a, b)] = reason
        return self.failures[(a, b)]


def order_views(
    T_base_tcp: np.ndarray, setup: Setup, q_start: np.ndarray
) -> tuple[list[int], list[str], bool]:
    """The views after the start in an order of short travel whose every straight move is
    feasible, the moves avoided on the way, and whether such an order was found (if not,
    the order of short travel).

    The shortest order by estimated move times (nearest neighbour, then 2-opt) is
    taken if its moves are feasible; an infeasible move is priced out (one way) and the
    order recomputed, :data:`~planner.margins.MAX_ORDER_REPAIRS` times; then a
    depth-first search over feasible moves, cheapest first, settles it.
    """
    moves = Moves.of(T_base_tcp, setup.model, q_start)
    cost = travel_costs(T_base_tcp, setup.limits)
    notes: list[str] = []
    order = shortest_open_path(cost)
    for _ in range(mg.MAX_ORDER_REPAIRS):
        bad = next(((a, b) for a, b in itertools.pairwise(order) if moves.failure(a, b)), None)
        if bad is None:
            return order, notes, True
        cost[bad] = math.inf
        notes.append(f"move {bad[0]}->{bad[1]} avoided: {moves.failure(*bad)}")
        order = shortest_open_path(cost)
        if not np.isfinite(sum(cost[a, b] for a, b in itertools.pairwise(order))):
            break  # no order by short travel avoids the moves found infeasible
    found = feasible_open_path(cost, moves)
    return (order, notes, False) if found is None else (found, notes, True)


def feasible_open_path(cost: np.ndarray, moves: Moves) -> list[int] | None:
    """An open path from node 0 through every node by feasible moves only: depth first,
    the cheapest move first; ``None`` if there is none or the search gives up after
    :data:`~planner.margins.MAX_ORDER_SEARCH_STEPS` steps."""
    n = len(cost)
    path, left = [0], set(range(1, n))
    branches = [sorted(left, key=lambda j: cost[0, j])]
    for _ in range(mg.MAX_ORDER_SEARCH_STEPS):
        if not left:
            return path
        if not branches[-1]:  # every continuation of this path is a dead end
            branches.pop()
            if not branches:
                return None
            left.add(path.pop())
            continue
        nxt = branches[-1].pop(0)
        if moves.failure(path[-1], nxt) is None:
            path.append(nxt)
            left.remove(nxt)
            branches.append(sorted(left, key=lambda j, a=nxt: cost[a, j]))
    return None


def shortest_open_path(cost: np.ndarray) -> list[int]:
    """An open path from node 0 through every node, short by ``cost``: nearest neighbour
    then 2-opt (segment reversals) until no reversal shortens it."""
    n = len(cost)
    order, left = [0], set(range(1, n))
    while left:
        nxt = min(left, key=lambda j: cost[order[-1], j])
        order.append(nxt)
        left.remove(nxt)

    def length(o: list[int]) -> float:
        return float(sum(cost[a, b] for a, b in itertools.pairwise(o)))

    improved = True
    while improved:
        improved = False
        for i in range(1, n - 1):
            for j in range(i + 1, n):
                cand = order[:i] + order[i : j + 1][::-1] + order[j + 1 :]
                if length(cand) < length(order) - 1e-12:
                    order, improved = cand, True
    return order
