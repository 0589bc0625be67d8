"""The graph's one key set: every variable of the static-object and the moving-target graph.

A target is rigid and has one pose per epoch: the moving board/wand has one per synced frame
set, a static object (or one static tag: a landmark, or a map tag refined with
graph.refine_tag_poses) one for the whole recording (epoch 0).

- world_from_cam(i): Pose3 of camera i
- target_from_world(target, epoch): Pose3 of a target at an epoch
- depth_scale(i): double, camera i's depth scale
- time_offset_ms(i): double, camera i's clock offset in ms (target.motion, graph/motion.py)
- intrinsics(i): Cal3_S2 of camera i (graph.refine_intrinsics, graph/intrinsics.py)
- FLOOR: OrientedPlane3, the floor in the world frame (moving target, ground.auto_align)
- map_point(j), tag_corner_point(tag, corner), chessboard_point(id): Point3 held by tight
  priors (in the target's frame), so the fast projection factors can be used
"""

from __future__ import annotations

import gtsam

MOVING_TARGET = 0  # the moving board/wand of target.moving
_EPOCH_BITS = 32

_X = gtsam.symbol_shorthand.X
_O = gtsam.symbol_shorthand.O
_S = gtsam.symbol_shorthand.S
_F = gtsam.symbol_shorthand.F
_L = gtsam.symbol_shorthand.L
_P = gtsam.symbol_shorthand.P
_Q = gtsam.symbol_shorthand.Q
_D = gtsam.symbol_shorthand.D
_K = gtsam.symbol_shorthand.K

FLOOR = _F(0)


def world_from_cam(cam: int) -> int:
    return _X(cam)


def target_from_world(target: int, epoch: int = 0) -> int:
    return _O((int(target) << _EPOCH_BITS) | int(epoch))


def tag_target(tag_id: int) -> int:
    """The target id of a single tag with its own pose (static landmark or refined map tag)."""
    return 1 + int(tag_id)


def depth_scale(cam: int) -> int:
    return _S(cam)


def time_offset_ms(cam: int) -> int:
    """Camera i's clock offset (ms): its exposures are at recorded time + offset."""
    return _D(cam)


def intrinsics(cam: int) -> int:
    """Camera i's calibration (fx, fy, cx, cy) when it is refined."""
    return _K(cam)


def map_point(index: int) -> int:
    return _L(index)


def tag_corner_point(tag_id: int, corner: int) -> int:
    return _P(int(tag_id) * 4 + int(corner))


def chessboard_point(point_id: int) -> int:
    return _Q(int(point_id))


def moving_target(epoch: int) -> int:
    """target_from_world of the moving target at an epoch (a synced frame set)."""
    return target_from_world(MOVING_TARGET, epoch)


def tag_pose(tag_id: int) -> int:
    """target_from_world of a single tag with its own pose (one epoch: it is static)."""
    return target_from_world(tag_target(tag_id))
