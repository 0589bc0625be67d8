"""Recordings in: every source yields CameraStream objects of plain Frames."""
