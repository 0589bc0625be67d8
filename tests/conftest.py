"""Shared test fixtures: one way to run the `extcal-graph` command (`run_cli`), one box map
(`box_map`). The `slow` marker (pyproject) tags the long simulator sweeps and end-to-end runs:
`pytest -m "not slow"` is the everyday subset, plain `pytest` runs everything (README)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import pytest

from extcal_graph.markers import MarkerMap, box_marker_map

# Marked `slow` here, in one place (besides @pytest.mark.slow in the files): modules whose
# fixtures render whole sessions, run the command end to end, or sweep many simulated rigs;
# single tests; tests using a slow fixture.
# `pytest -m "not slow"` must stay under 60 s wall on 2 cores (README, Development).
SLOW_MODULES = {
    "test_accuracy_sim.py",  # 12 rendered 4-camera rigs
    "test_baselines.py",  # every baseline on several rigs, CRLB
    "test_charuco.py",  # rendered moving ChArUco sessions
    "test_cli.py",  # the command end to end (subprocesses, multirun)
    "test_ground.py",  # rendered sessions with floor
    "test_interrupt.py",  # signals to running commands
    "test_legacy_cli.py",
    "test_legacy_json.py",  # both commands end to end (module fixtures of ~15 s each)
    "test_moving.py",  # moving-target graphs over many frames
    "test_moving_ground.py",
    "test_reliability.py",  # fault sweeps
    "test_report.py",  # HTML report, headless browser
    "test_source_svo2.py",  # SVO2 files + stereo matching
    "test_tagslam_calibration.py",  # the real 8-camera data set, calibrated
    "test_tagslam_data.py",  # the real 8-camera bags, read (a shared fixture of ~2 s)
}
# single slow tests of otherwise fast modules, "file.py::test_name" (measured with --durations:
# above ~1.5 s of CPU each; parametrized tests by their name, all cases)
SLOW_TESTS = {
    "test_bad_inputs.py::test_the_unmodified_session_calibrates",
    "test_bad_inputs.py::test_frames_csv_gap_is_a_warning_and_the_run_goes_on",
    "test_bad_inputs.py::test_second_run_into_one_folder_owns_its_figures",
    "test_bad_inputs.py::test_one_camera_without_detections_fails_its_gate_the_other_passes",
    "test_bad_inputs.py::test_object_bumped_mid_recording_fails_with_the_frame",
    "test_bad_inputs.py::test_sigint_during_the_report_lists_the_report",
    "test_bad_inputs.py::test_every_key_a_message_names_is_accepted_by_the_cli",
    "test_bad_inputs.py::test_a_still_object_passes_the_stillness_check",
    "test_bad_inputs.py::test_the_maps_dictionary_is_used_unless_the_user_sets_one",
    "test_bad_inputs.py::test_tags_from_another_dictionary",
    "test_bad_inputs.py::test_cameras_that_are_copies_of_one_recording_are_a_warning",
    "test_bad_inputs.py::test_depth_without_one_valid_value_is_a_warning",
    "test_bad_inputs.py::test_unreadable_camera_folder_or_image_says_permission_denied",
    "test_bad_inputs.py::test_no_camera_with_depth_skips_the_cloud_and_says_so",
    "test_consider.py::test_tag_placement_errors_are_covered_by_the_map_consider",
    "test_consider.py::test_intrinsics_errors_of_the_stated_size_are_covered",
    "test_consider.py::test_moving_target_consider_matches_a_re_solve_and_reaches_the_other_cameras",
    "test_detect.py::test_edges_meet_goal_and_beat_subpix_on_default_rig",
    "test_detect.py::test_lens_distortion_handled_with_intrinsics",
    "test_folds.py::test_folds_expose_a_sigma_that_ignores_per_view_errors",
    "test_folds.py::test_folds_agree_with_an_honest_sigma",
    "test_motion.py::test_sim_offsets_recovered_and_without_the_model_worse",
    "test_priors.py::test_moving_depth_poor_cameras_keep_their_scale_at_the_prior",
    "test_sim_realism.py::test_streams_carry_stated_intrinsics_truth_the_drawn_ones",
    "test_source_video.py::test_caliscope_calibration_agrees_with_caliscope",
    "test_tools.py::test_map_board_errors_write_nothing",
    "test_tools.py::test_map_usage",
    "test_tools.py::test_sim_usage_and_bad_arguments",
    "test_bad_inputs.py::test_detections_bag_corners_image_values",
    "test_bad_inputs.py::test_depth_in_millimetres",
    "test_bad_inputs.py::test_truncated_png_fails_mid_run_naming_the_file",
    "test_bad_inputs.py::test_unknown_dictionary_is_a_usage_error",
    "test_bad_inputs.py::test_bad_intrinsics",
    "test_bad_inputs.py::test_recording_with_zero_detections",
    "test_bad_inputs.py::test_output_json_under_a_regular_file",
    "test_bad_inputs.py::test_false_accept_sweep_flags_the_new_faults",
    "test_bad_inputs.py::test_ros2_image_labelled_rgb8_holding_mono8_data",
    "test_bad_inputs.py::test_detections_parquet_with_zero_rows",
    "test_bad_inputs.py::test_camera_json_implausible_sizes_name_the_right_key",
    "test_bad_inputs.py::test_ros2_bag_camera_without_its_image_topic",
    "test_bad_inputs.py::test_parquet_wrong_column_type",
    "test_consider.py::test_fixed_treatment_and_unstated_sigma_add_nothing",
    "test_markers.py::test_single_bit_flips_of_a_saved_map_never_load_changed_values",
    "test_noise.py::test_core_only_mean_square_corrects_for_the_absorbed_parameters",
    "test_noise.py::test_a_noisier_camera_gets_its_own_larger_level_in_the_graph",
    "test_priors.py::test_moving_pixel_level_recovers_the_simulated_corner_noise",
    "test_priors.py::test_static_depth_poor_cameras_keep_their_scale_at_the_prior",
    "test_properties.py::test_composition_inversion_and_point_transforms",
    "test_source_video.py::test_one_video_calibrates_through_the_command",
    "test_source_video.py::test_sim_videos_calibrate_to_the_truth",
    "test_tools.py::test_map_board_charuco_and_png",
    "test_edges.py::test_edge_model_is_more_accurate_and_honest_on_line_structured_corner_errors",
    "test_edges.py::test_our_detector_on_rendered_frames_has_the_edge_line_structure",
    "test_edges.py::test_simulated_edge_errors_are_the_line_parameters_the_graph_reads",
    "test_graph_static.py::test_accuracy_and_sigma_honesty_over_seeds",
    "test_graph_static.py::test_independent_frames_would_shrink_sigma_dishonestly",
    "test_graph_static.py::test_tag_pose_refinement_absorbs_a_hand_built_box",
    "test_sim.py::test_rendered_corners_match_projected_truth",
    "test_sim.py::test_distractor_renders_and_is_detected",
    "test_source_rosbag2.py::test_multi_camera_mcap_bag_round_trip_calibrates",
    "test_source_rosbag2.py::test_db3_compressed_mm_depth_old_topic_names",
}


# fixtures that render or measure for seconds: every test that uses one is slow
SLOW_FIXTURES = {
    "full_res_views",  # test_detect.py: rendered 1080p views of the box
    "real_session",  # test_sim_realism.py: a rendered session with the realistic chain
    "measured",  # test_real_corners.py: the real-corner measurement script
}


def pytest_collection_modifyitems(config, items):
    modules, names = set(), set()
    for item in items:
        module = item.path.name
        name = f"{module}::{item.originalname}"
        modules.add(module)
        names.add(name)
        uses = set(getattr(item, "fixturenames", ()))
        if module in SLOW_MODULES or name in SLOW_TESTS or uses & SLOW_FIXTURES:
            item.add_marker(pytest.mark.slow)
    # a renamed test must not leave the fast subset silently (only checked for full modules)
    whole_modules = not any("::" in str(a) for a in config.args)
    if whole_modules and not config.getoption("keyword") and not config.getoption("deselect"):
        stale = sorted(n for n in SLOW_TESTS if n.split("::")[0] in modules and n not in names)
        if stale:
            raise pytest.UsageError(f"tests/conftest.py SLOW_TESTS names no test: {stale}")


class CliRun(NamedTuple):
    """One run of the command: exit code, stdout, stderr, and the result JSON's path."""

    code: int
    out: str
    err: str
    json: Path


def _run_cli(cwd: Path, *overrides: str, capsys=None) -> CliRun:
    """`extcal-graph <overrides>` with Hydra's run folder under `cwd` and, unless an override
    sets it, output.json=cwd/out/result.json. With `capsys`: in this process (Hydra and all,
    fast); without: as a subprocess `python -m extcal_graph.cli` (the real entry point)."""
    cwd = Path(cwd)
    out = cwd / "out" / "result.json"
    args = [*overrides, f"hydra.run.dir={cwd / 'hydra'}"]
    if not any(o.startswith("output.json=") for o in overrides):
        args.append(f"output.json={out}")
    else:
        out = Path(next(o for o in overrides if o.startswith("output.json=")).split("=", 1)[1])
    if capsys is None:
        proc = subprocess.run([sys.executable, "-m", "extcal_graph.cli", *args], cwd=cwd,
                              capture_output=True, text=True, timeout=600)  # fmt: skip
        return CliRun(proc.returncode, proc.stdout, proc.stderr, out)
    from extcal_graph import cli

    saved = sys.argv
    sys.argv = ["extcal-graph", *args]
    try:
        cli.main()
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    finally:
        sys.argv = saved
    captured = capsys.readouterr()
    return CliRun(code, captured.out, captured.err, out)


@pytest.fixture(scope="session")
def run_cli():
    """The command runner `run_cli(cwd, *overrides, capsys=None) -> CliRun` (see `_run_cli`)."""
    return _run_cli


@pytest.fixture(scope="session")
def box_map() -> MarkerMap:
    """The built-in 600 mm box with one 450 mm AprilTag 36h11 per face (ids 21-26)."""
    return box_marker_map()
