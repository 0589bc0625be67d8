"""The one frame-source interface every recording reader implements."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from extcal_graph.camera import IntrinsicsSigma, PinholeIntrinsics


@dataclass
class Frame:
    """One frame of one camera.

    image: (H, W) uint8 grey or (H, W, 3) uint8 BGR, the rectified left image.
    depth_m: (H, W) float32 Z along the optical axis in metres; NaN / inf / <= 0 invalid.
    confidence: (H, W) float32 in the ZED convention 1..100, LOW = confident.
    """

    index: int
    timestamp_ns: int
    image: np.ndarray
    depth_m: np.ndarray | None = None
    confidence: np.ndarray | None = None


class CameraStream(Protocol):
    """One camera's recording: metadata plus a lazy, bounded-memory frame iterator."""

    name: str
    serial: str | None
    intrinsics: PinholeIntrinsics

    def frames(self) -> Iterator[Frame]: ...

    def __len__(self) -> int: ...


@dataclass
class InMemoryStream:
    """A CameraStream over frames already in memory (simulator, tests)."""

    name: str
    intrinsics: PinholeIntrinsics
    frame_list: list[Frame]
    serial: str | None = None
    intrinsics_sigma: IntrinsicsSigma | None = None  # stated uncertainty (None: exact)

    def frames(self) -> Iterator[Frame]:
        yield from self.frame_list

    def __len__(self) -> int:
        return len(self.frame_list)
