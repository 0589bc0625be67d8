"""Simulated rig: ray-cast images, depth and confidence of a tagged object, with ground truth.

Public API (see docs/simulator.md):
- rig: SimCamera, RigSpec, default_rig, camera_looking_at, upright_look_at, floor_offset_for
- render: Distractor, Scene, RenderedView, build_scene, render_view, cast_pixels, marker_cells
- session: SimConfig, SimSession, SimTruth, SimStream, StereoPair, simulate_session,
  render_stereo_frames, spare_print_distractor, make_scene, right_from_left_pose,
  session_dictionary
- export.write_sim_session (open folder format + truth.json), edgefit (renderer geometry check)
"""

from extcal_graph.sim.render import (
    Distractor,
    RenderedView,
    Scene,
    build_scene,
    cast_pixels,
    marker_cells,
    render_view,
)
from extcal_graph.sim.rig import (
    RigSpec,
    SimCamera,
    camera_looking_at,
    default_rig,
    floor_offset_for,
    upright_look_at,
)
from extcal_graph.sim.session import (
    SimConfig,
    SimSession,
    SimStream,
    SimTruth,
    StereoPair,
    make_scene,
    render_stereo_frames,
    right_from_left_pose,
    session_dictionary,
    simulate_session,
    spare_print_distractor,
)

__all__ = [
    "Distractor",
    "RenderedView",
    "RigSpec",
    "Scene",
    "SimCamera",
    "SimConfig",
    "SimSession",
    "SimStream",
    "SimTruth",
    "StereoPair",
    "build_scene",
    "camera_looking_at",
    "cast_pixels",
    "default_rig",
    "floor_offset_for",
    "make_scene",
    "marker_cells",
    "render_stereo_frames",
    "render_view",
    "right_from_left_pose",
    "session_dictionary",
    "simulate_session",
    "spare_print_distractor",
    "upright_look_at",
]
