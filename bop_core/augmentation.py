"""Trajectory projection onto other objects (paper section 4.2, eqs. 4-6).

Frames. Everything is expressed in one fixed world frame ``W`` (for a platform: its map
or robot-base frame). A waypoint ``T_k`` is the pose ``T_W_controlled`` of the controlled
frame (end effector, fork carriage, vehicle base) at step ``k``; object poses are
``T_W_object``. Positions are in metres.

Given source waypoints ``T_k^src`` recorded while acting on a source object at
``T_src_start``, the projection onto a target object at ``T_tgt_start`` is

1. re-basing (eq. 4): ``T_align = T_tgt_start T_src_start^-1`` and
   ``T_k^align = T_align T_k^src``, so every waypoint keeps its pose relative to the
   object (``T_tgt_start^-1 T_k^align == T_src_start^-1 T_k^src``);
2. the residual to the desired end pose ``T_end`` (eq. 5): rotation
   ``R_res = R_end (R_K^align)^T`` and translation ``p_res = w_end - w_K^align``. The
   translation is taken about the last waypoint (world axes), not about the world origin:
   with the origin convention ``T_end (T_K^align)^-1`` literally, the end position would
   miss ``w_end`` by ``(I - R_res) w_K^align`` whenever ``R_res != I``;
3. spreading (eq. 6) along the normalised arc length ``alpha_k = l_k / l_K`` of the aligned
   positions: ``w_k = w_k^align + alpha_k p_res`` and
   ``R_k = Slerp(alpha_k; I, R_res) R_k^align``.

``T_end`` is either given, or derived from the objects' end poses so that the last
waypoint keeps its pose relative to the object at the end of the segment:
``T_end = T_tgt_end T_src_end^-1 T_K^src``. Without either the residual is the identity.
As an extension, ``start_pose`` (where the controlled frame really starts) adds a start
residual spread with weights ``1 - alpha_k``, so the first waypoint equals ``start_pose``.

``alpha`` falls back to the cumulative rotation angle when all positions coincide, and to
the waypoint index when the rotations coincide too, so degenerate paths never divide by
zero. K = 2 (:func:`navigation_endpoints`) remaps a start and a goal; the platform's motion
planner generates the connecting trajectory.

Poses may be given as :class:`~bop_core.geometry.Pose`, :class:`PoseEstimate`, a homogeneous
``(4, 4)`` array, or a ``(position (3,), quaternion (4,) x-y-z-w)`` pair; waypoints as a
``(K, 4, 4)`` array, a ``(positions (K, 3), quaternions (K, 4))`` pair or a sequence of
poses. Results come back in the form the waypoints were given in (a sequence comes back
as a list of :class:`Pose`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from bop_core.errors import BopError, GeometryError
from bop_core.geometry import Pose, PoseEstimate

#: Paths shorter than this (metres, relative to the coordinates' magnitude) count as zero.
ZERO_LENGTH_RELATIVE = 1e-9
#: Rotation paths shorter than this (radians) count as zero.
ZERO_ANGLE = 1e-9

WaypointForm = Literal["matrices", "arrays", "poses"]


class AugmentationError(BopError):
    """The projection was asked something contradictory (e.g. two ways to give the end pose)."""


def se3_matrix(pose: Any, name: str = "pose") -> np.ndarray:
    """A validated homogeneous ``(4, 4)`` matrix from any supported pose form.

    Accepts :class:`Pose`, :class:`PoseEstimate` (its ``pose``), a ``(4, 4)`` array, or a
    ``(position, quaternion)`` pair (quaternion ``x, y, z, w``; a scipy ``Rotation`` or a
    ``(3, 3)`` matrix also works in second place). Raises :class:`GeometryError` naming
    ``name`` when the input is none of these or not a proper rigid transform.
    """
    if isinstance(pose, PoseEstimate):
        pose = pose.pose
    if isinstance(pose, Pose):
        return pose.as_matrix()
    try:
        if isinstance(pose, tuple | list) and len(pose) == 2:
            position, rotation = pose
            if isinstance(rotation, Rotation):
                return Pose.from_rotation(rotation, position).as_matrix()
            rot = np.asarray(rotation, dtype=float)
            if rot.shape == (3, 3):
                matrix = np.eye(4)
                matrix[:3, :3] = rot
                matrix[:3, 3] = np.asarray(position, dtype=float)
                return Pose.from_matrix(matrix).as_matrix()
            return Pose(position=position, quaternion=rotation).as_matrix()
        array = np.asarray(pose, dtype=float)
    except GeometryError as exc:
        raise GeometryError(f"{name}: {exc}") from exc
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name} is not a pose: {exc}") from exc
    if array.shape != (4, 4):
        raise GeometryError(f"{name} must be a Pose, a (4, 4) matrix or a (position, "
                            f"quaternion) pair; got an array of shape {array.shape}")
    try:
        return Pose.from_matrix(array).as_matrix()
    except GeometryError as exc:
        raise GeometryError(f"{name}: {exc}") from exc


def waypoint_matrices(waypoints: Any) -> tuple[np.ndarray, WaypointForm]:
    """``(K, 4, 4)`` matrices from any supported waypoint form, and which form it was."""
    if isinstance(waypoints, tuple) and len(waypoints) == 2 and not isinstance(
            waypoints[0], Pose | PoseEstimate):
        try:
            positions = np.asarray(waypoints[0], dtype=float)
            quaternions = np.asarray(waypoints[1], dtype=float)
        except (TypeError, ValueError):  # ragged: a pair of (position, quaternion) poses
            positions = quaternions = np.zeros(0)
        if positions.ndim == 2 and positions.shape[1] == 3 and quaternions.shape == (
                len(positions), 4):
            return matrices_from_arrays(positions, quaternions), "arrays"
    if isinstance(waypoints, np.ndarray) and waypoints.ndim == 3:
        if waypoints.shape[1:] != (4, 4):
            raise GeometryError(f"waypoints must have shape (K, 4, 4), got {waypoints.shape}")
        stack = np.stack([se3_matrix(w, f"waypoint {k}") for k, w in enumerate(waypoints)])
        return stack, "matrices"
    if isinstance(waypoints, Sequence) and not isinstance(waypoints, str):
        if len(waypoints) == 0:
            return np.zeros((0, 4, 4)), "poses"
        stack = np.stack([se3_matrix(w, f"waypoint {k}") for k, w in enumerate(waypoints)])
        return stack, "poses"
    raise GeometryError("waypoints must be a (K, 4, 4) array, a (positions (K, 3), "
                        "quaternions (K, 4)) pair or a sequence of poses")


def matrices_from_arrays(positions: np.ndarray, quaternions: np.ndarray) -> np.ndarray:
    """``(K, 4, 4)`` from positions ``(K, 3)`` in metres and unit quaternions ``(K, 4)`` xyzw."""
    positions = np.asarray(positions, dtype=float)
    quaternions = np.asarray(quaternions, dtype=float)
    if not (np.isfinite(positions).all() and np.isfinite(quaternions).all()):
        raise GeometryError("waypoint positions and quaternions must be finite")
    norms = np.linalg.norm(quaternions, axis=1)
    if np.any(np.abs(norms - 1.0) > 1e-3):
        k = int(np.argmax(np.abs(norms - 1.0)))
        raise GeometryError(f"waypoint {k}: quaternion (x, y, z, w) has norm {norms[k]:.6g}; "
                            "expected a unit quaternion")
    stack = np.tile(np.eye(4), (len(positions), 1, 1))
    stack[:, :3, :3] = Rotation.from_quat(quaternions).as_matrix()
    stack[:, :3, 3] = positions
    return stack


def arrays_from_matrices(stack: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``(K, 3)`` and quaternions ``(K, 4)`` (x, y, z, w) of a ``(K, 4, 4)`` stack."""
    return stack[:, :3, 3].copy(), Rotation.from_matrix(stack[:, :3, :3]).as_quat()


def _in_form(stack: np.ndarray, form: WaypointForm) -> Any:
    if form == "matrices":
        return stack
    if form == "arrays":
        return arrays_from_matrices(stack)
    return [Pose.from_matrix(m) for m in stack]


def _inverse(matrix: np.ndarray) -> np.ndarray:
    inverse = np.eye(4)
    inverse[:3, :3] = matrix[:3, :3].T
    inverse[:3, 3] = -matrix[:3, :3].T @ matrix[:3, 3]
    return inverse


def _heading(matrix: np.ndarray, name: str) -> float:
    """Yaw (radians) of the frame's x axis projected on the world x-y plane."""
    x_axis = matrix[:3, 0]
    if np.hypot(x_axis[0], x_axis[1]) < 1e-6:
        raise GeometryError(f"{name}: its x axis is vertical, so it has no planar heading; "
                            "use planar=False")
    return float(np.arctan2(x_axis[1], x_axis[0]))


def alignment_transform(source_object_pose: Any, target_object_pose: Any,
                        planar: bool = False) -> np.ndarray:
    """``T_align = T_tgt T_src^-1`` (eq. 4) as ``(4, 4)``, world frame to world frame.

    With ``planar`` the alignment is restricted to a rotation about the world z axis (the
    difference of the objects' headings) and a horizontal translation, as for ground
    vehicles whose height and tilt must not follow perception noise of the object.
    """
    source = se3_matrix(source_object_pose, "source object pose")
    target = se3_matrix(target_object_pose, "target object pose")
    if not planar:
        return target @ _inverse(source)
    yaw = _heading(target, "target object pose") - _heading(source, "source object pose")
    align = np.eye(4)
    align[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    shift = target[:3, 3] - align[:3, :3] @ source[:3, 3]
    align[:2, 3] = shift[:2]
    return align


def arc_length_fractions(stack: np.ndarray) -> np.ndarray:
    """Normalised arc length ``alpha_k = l_k / l_K`` in ``[0, 1]`` of ``(K, 4, 4)`` waypoints.

    ``l_k`` is the cumulative Euclidean path length (metres) up to waypoint ``k``. When
    the path has zero length the cumulative rotation angle is used instead, and when that
    is zero too the index fraction ``k / (K - 1)``. ``alpha_0 = 0`` and ``alpha_{K-1} = 1``.
    """
    count = len(stack)
    if count < 2:
        raise GeometryError(f"need at least 2 waypoints to distribute a residual, got {count}")
    positions = stack[:, :3, 3]
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    scale = max(1.0, float(np.abs(positions).max()))
    if steps.sum() <= ZERO_LENGTH_RELATIVE * scale:
        rotations = Rotation.from_matrix(stack[:, :3, :3])
        steps = (rotations[:-1].inv() * rotations[1:]).magnitude()
        if steps.sum() <= ZERO_ANGLE:
            steps = np.ones(count - 1)
    cumulative = np.concatenate([[0.0], np.cumsum(steps)])
    return cumulative / cumulative[-1]


def _spread(stack: np.ndarray, end: np.ndarray | None, start: np.ndarray | None) -> np.ndarray:
    """Eq. 6 (plus the optional start residual) applied to aligned waypoints."""
    if end is None and start is None:
        return stack.copy()
    alpha = arc_length_fractions(stack)
    positions = stack[:, :3, 3].copy()
    rotations = Rotation.from_matrix(stack[:, :3, :3])
    if start is not None:
        start_rotvec = (Rotation.from_matrix(start[:3, :3]) * rotations[0].inv()).as_rotvec()
        positions += (1.0 - alpha)[:, None] * (start[:3, 3] - positions[0])
        rotations = Rotation.from_rotvec((1.0 - alpha)[:, None] * start_rotvec) * rotations
    if end is not None:
        last = stack[-1]
        end_rotvec = (Rotation.from_matrix(end[:3, :3])
                      * Rotation.from_matrix(last[:3, :3]).inv()).as_rotvec()
        positions += alpha[:, None] * (end[:3, 3] - last[:3, 3])
        rotations = Rotation.from_rotvec(alpha[:, None] * end_rotvec) * rotations
    result = np.tile(np.eye(4), (len(stack), 1, 1))
    result[:, :3, :3] = rotations.as_matrix()
    result[:, :3, 3] = positions
    return result


def project_waypoints(waypoints: Any, source_object_pose: Any, target_object_pose: Any, *,
                      target_end_pose: Any = None, source_object_end_pose: Any = None,
                      target_object_end_pose: Any = None, start_pose: Any = None,
                      planar: bool = False) -> Any:
    """Project K >= 2 source waypoints onto a target object (eqs. 4-6).

    ``waypoints``: ``T_W_controlled`` of the source demonstration (see the module
    docstring for the accepted forms). ``source_object_pose`` / ``target_object_pose``:
    ``T_W_object`` at the start of the segment. The desired end pose of the controlled
    frame is ``target_end_pose`` if given, else derived from ``source_object_end_pose``
    and ``target_object_end_pose`` (both needed), else the re-based last waypoint (no
    residual). ``start_pose``, when given, is where the controlled frame starts on the
    target; the first projected waypoint then equals it. ``planar`` restricts the
    alignment to yaw and horizontal translation (:func:`alignment_transform`).

    Returns the projected waypoints in the form they were given in. Raises
    :class:`GeometryError` for malformed poses or fewer than two waypoints, and
    :class:`AugmentationError` for contradictory end-pose arguments.
    """
    stack, form = waypoint_matrices(waypoints)
    if len(stack) < 2:
        raise GeometryError(f"project_waypoints needs at least 2 waypoints (K >= 2), got "
                            f"{len(stack)}")
    align = alignment_transform(source_object_pose, target_object_pose, planar=planar)
    aligned = align @ stack
    given_ends = (source_object_end_pose is not None, target_object_end_pose is not None)
    if target_end_pose is not None and any(given_ends):
        raise AugmentationError("give the end pose either as target_end_pose or through "
                                "the two object end poses, not both")
    if given_ends[0] != given_ends[1]:
        raise AugmentationError("source_object_end_pose and target_object_end_pose must be "
                                "given together (the end pose is derived from both)")
    end = None
    if target_end_pose is not None:
        end = se3_matrix(target_end_pose, "target end pose")
    elif all(given_ends):
        end = (se3_matrix(target_object_end_pose, "target object end pose")
               @ _inverse(se3_matrix(source_object_end_pose, "source object end pose"))
               @ stack[-1])
    start = se3_matrix(start_pose, "start pose") if start_pose is not None else None
    return _in_form(_spread(aligned, end, start), form)


def navigation_endpoints(source_start: Any, source_goal: Any, source_object_pose: Any,
                         target_object_pose: Any, *, robot_start: Any = None,
                         target_goal: Any = None, planar: bool = True) -> tuple[Pose, Pose]:
    """The K = 2 case: remap a navigation skill's start and goal onto a target object.

    ``source_start`` / ``source_goal`` are the vehicle poses ``T_W_base`` at the start and
    end of the source demonstration, ``source_object_pose`` / ``target_object_pose`` the
    objects' ``T_W_object``. The goal keeps its pose relative to the object; the start is
    ``robot_start`` when given (where the vehicle really is) and the re-based source start
    otherwise. ``target_goal`` overrides the goal. ``planar`` (default for vehicles)
    restricts the alignment to yaw and horizontal translation. Returns ``(start, goal)``
    as :class:`Pose`; the platform's motion planner connects them.
    """
    projected = project_waypoints([source_start, source_goal], source_object_pose,
                                  target_object_pose, target_end_pose=target_goal,
                                  start_pose=robot_start, planar=planar)
    return projected[0], projected[1]


def waypoints_at_breakpoints(poses: np.ndarray, breakpoints: Sequence[int]) -> np.ndarray:
    """The waypoint skeleton of a trajectory: its poses at the start, each breakpoint, and end.

    ``poses`` is a ``(T, 4, 4)`` stack of ``T_W_controlled`` (e.g. the integrated control
    reference of a demonstration) and ``breakpoints`` sample indices in ``(0, T)`` (from
    :mod:`bop_core.segmentation`). Returns ``(K, 4, 4)`` with ``K = len(breakpoints) + 2``.
    """
    stack = np.asarray(poses, dtype=float)
    if stack.ndim != 3 or stack.shape[1:] != (4, 4) or len(stack) < 2:
        raise GeometryError(f"poses must be a (T, 4, 4) stack with T >= 2, got {stack.shape}")
    indices = [0, *[int(b) for b in breakpoints], len(stack) - 1]
    if any(b <= a for a, b in zip(indices[:-1], indices[1:], strict=True)):
        raise GeometryError(f"breakpoints {list(breakpoints)} must be strictly increasing "
                            f"and inside (0, {len(stack) - 1})")
    return stack[indices].copy()
