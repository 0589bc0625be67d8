"""The single place that imports Open3D: preloads libusb from `libusb-package` first.

Open3D wheels link against libusb-1.0.so.0, which a fresh machine lacks (see docs/install.md).
"""

from __future__ import annotations

import ctypes
import functools


@functools.cache
def open3d():  # noqa: ANN201 - returns the module
    import libusb_package

    ctypes.CDLL(str(libusb_package.get_library_path()), mode=ctypes.RTLD_GLOBAL)
    import open3d as o3d

    return o3d
