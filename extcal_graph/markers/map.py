"""Marker maps: the calibration object's tag corners in its own frame (metres).

Corner order per tag: TL, TR, BR, BL as OpenCV's ArUco detector reports them, the face seen from
outside.

Box object frame (`extcal-graph-map box`): origin at the box centre, +Z up through the top face,
front face at -Y, back at +Y, right at +X, left at -X, bottom at -Z.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from extcal_graph.geometry import transform_points

DEFAULT_BOX_IDS = {"bottom": 21, "back": 22, "top": 23, "front": 24, "left": 25, "right": 26}

# Outward normal and in-face "up" direction of each box face, in the object frame.
BOX_FACE_FRAMES = {
    "bottom": ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
    "back": ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    "top": ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    "front": ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),
    "left": ((-1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "right": ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
}


def tag_normal(corners_m: np.ndarray) -> np.ndarray:
    """Outward unit normal of one tag from its corners (TL, TR, BR, BL seen from outside:
    TL->TR is "right", TL->BL is "down", and right x down points into the object)."""
    c = np.asarray(corners_m, dtype=float)
    n = -np.cross(c[1] - c[0], c[3] - c[0])
    return n / np.linalg.norm(n)


def tag_viewing_cos(corners_m: np.ndarray, eye_m: np.ndarray) -> float:
    """cos of the angle between a tag's outward normal and its direction to a viewpoint."""
    v = np.asarray(eye_m, dtype=float) - np.asarray(corners_m, dtype=float).mean(axis=0)
    return float(tag_normal(corners_m) @ v / np.linalg.norm(v))


def tag_planes(corners_by_id: dict[int, np.ndarray]) -> dict[int, tuple[np.ndarray, float]]:
    """Plane (n, d) with n.X + d = 0 of every tag, n pointing out of the face."""
    planes = {}
    for tag_id, c in corners_by_id.items():
        n = tag_normal(c)
        planes[tag_id] = (n, -float(n @ c.mean(axis=0)))
    return planes


@dataclass
class MarkerFace:
    """One rigid face of the object: tag ids and their corners (N, 4, 3) in metres."""

    name: str
    ids: np.ndarray
    corners_m: np.ndarray

    @property
    def normal(self) -> np.ndarray:
        """Outward unit normal of the face, from its first tag's corner winding."""
        return tag_normal(self.corners_m[0])

    @property
    def centre_m(self) -> np.ndarray:
        return self.corners_m.reshape(-1, 3).mean(axis=0)


@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco board on one face of the map, by its OpenCV parameters, so its chessboard
    corners (the saddle points between the black squares) can be detected and used as points.

    cols x rows squares of side square_m, markers of side marker_m with ids marker_ids (OpenCV
    order), dictionary an OpenCV name. object_from_board maps OpenCV's board frame (origin at
    the printed top-left corner, x right, y down, z into the board) into the map's frame.
    Chessboard corner k (OpenCV's charuco id, row-major over the (cols-1) x (rows-1) inner
    corners) sits at ((k % (cols-1) + 1) * square_m, (k // (cols-1) + 1) * square_m, 0) in the
    board frame; its map-wide point id is the board's first_point_id + k.
    """

    face: str
    cols: int
    rows: int
    square_m: float
    marker_m: float
    dictionary: str
    marker_ids: tuple[int, ...]
    legacy_pattern: bool = False
    object_from_board: tuple[float, ...] = tuple(np.eye(4).ravel().tolist())  # 4x4 row-major
    first_point_id: int = 0

    @property
    def n_points(self) -> int:
        return (self.cols - 1) * (self.rows - 1)

    @property
    def point_ids(self) -> np.ndarray:
        return self.first_point_id + np.arange(self.n_points)

    def board_points_m(self) -> np.ndarray:
        """(K, 3) chessboard corners in the board frame, in charuco id order."""
        k = np.arange(self.n_points)
        n = self.cols - 1
        return np.column_stack(
            [(k % n + 1) * self.square_m, (k // n + 1) * self.square_m, np.zeros(len(k))]
        )

    def points_m(self) -> np.ndarray:
        """(K, 3) chessboard corners in the map's (object) frame."""
        T = np.asarray(self.object_from_board, dtype=float).reshape(4, 4)
        return transform_points(T, self.board_points_m())

    def to_json(self) -> dict:
        return {
            "face": self.face,
            "cols": self.cols,
            "rows": self.rows,
            "square_m": self.square_m,
            "marker_m": self.marker_m,
            "dictionary": self.dictionary,
            "marker_ids": list(self.marker_ids),
            "legacy_pattern": self.legacy_pattern,
            "object_from_board": np.asarray(self.object_from_board).reshape(4, 4).tolist(),
        }


@dataclass
class MarkerMap:
    """All faces of a calibration object. `has_face_metadata` is False when the map had no
    `name`/`ids` face grouping: detection still works, ground alignment is unavailable.
    `warnings` holds the loader's non-fatal findings (also logged)."""

    faces: list[MarkerFace]
    has_face_metadata: bool = True
    source: Path | None = None
    warnings: list[str] = field(default_factory=list)
    dictionary: str | None = None  # e.g. "DICT_APRILTAG_36h11" when the file records it
    # ChArUco boards of the map (their chessboard corners are extra points); first_point_id is
    # renumbered in list order, so point ids are unique across the map.
    charuco: list[CharucoSpec] = field(default_factory=list)
    # stated placement error of each tag (per axis; None: the default of the map's kind,
    # docs/method.md "Error budget"); the parquet metadata entries tag_sigma_mm / tag_sigma_deg
    tag_sigma_mm: float | None = None
    tag_sigma_deg: float | None = None

    def __post_init__(self) -> None:
        first, boards = 0, []
        for b in self.charuco:
            boards.append(replace(b, first_point_id=first))
            first += b.n_points
        self.charuco = boards

    @property
    def ids(self) -> np.ndarray:
        return np.concatenate([f.ids for f in self.faces]).astype(int)

    def chessboard_points_by_id(self) -> dict[int, np.ndarray]:
        """Map-wide chessboard point id -> (3,) metres in the object frame (empty: no ChArUco)."""
        return {
            int(i): p for b in self.charuco for i, p in zip(b.point_ids, b.points_m(), strict=True)
        }

    def corners_by_id(self) -> dict[int, np.ndarray]:
        return {int(i): f.corners_m[k] for f in self.faces for k, i in enumerate(f.ids.astype(int))}

    def face_of_id(self, marker_id: int) -> MarkerFace | None:
        for f in self.faces:
            if int(marker_id) in set(int(i) for i in f.ids):
                return f
        return None

    def face_named(self, name: str) -> MarkerFace | None:
        for f in self.faces:
            if f.name == name:
                return f
        return None

    def tag_size_m(self, marker_id: int) -> float:
        c = self.corners_by_id()[int(marker_id)]
        return float(np.mean(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)))


def tag_corners_on_face(
    centre: np.ndarray, normal: np.ndarray, up: np.ndarray, tag_size_m: float
) -> np.ndarray:
    """TL, TR, BR, BL corners of a square tag centred at `centre`, seen from outside the face."""
    n = np.asarray(normal, dtype=float)
    u = np.asarray(up, dtype=float)
    r = np.cross(u, n)
    h = tag_size_m / 2.0
    c = np.asarray(centre, dtype=float)
    return np.array([c + h * (-r + u), c + h * (r + u), c + h * (r - u), c + h * (-r - u)])


def box_marker_map(
    box_size_m: float = 0.6, tag_size_m: float = 0.45, ids: dict[str, int] | None = None
) -> MarkerMap:
    """The map of a cube with one tag centred on each face (default: 600 mm box, 450 mm tags)."""
    ids = dict(DEFAULT_BOX_IDS if ids is None else ids)
    if tag_size_m >= box_size_m:
        raise ValueError(
            f"tag size {tag_size_m} m must be smaller than the box side {box_size_m} m"
        )
    faces = []
    for name, marker_id in ids.items():
        normal, up = BOX_FACE_FRAMES[name]
        centre = np.asarray(normal) * box_size_m / 2.0
        corners = tag_corners_on_face(centre, normal, up, tag_size_m)
        faces.append(MarkerFace(name=name, ids=np.array([marker_id]), corners_m=corners[None]))
    return MarkerMap(faces=faces, has_face_metadata=True)
