"""`extcal-graph`: the Hydra command line. With no arguments it calibrates the built-in
simulated rig. Exit codes: docs/exit-codes.md (0 all gates pass, 3 a gate failed, ...)."""

from __future__ import annotations

import importlib
import logging
import sys
import threading
import time
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, ListConfig, OmegaConf

from extcal_graph.camera import LENS_EQUIDISTANT, LENS_PINHOLE, fisheye_1080p
from extcal_graph.checks import run_checks
from extcal_graph.config import pipeline_config
from extcal_graph.config_checks import check_config, check_overrides, use_map_dictionary
from extcal_graph.errors import ConfigError, ExitCode, InputError, permission_denied
from extcal_graph.interrupt import StageLog, signals_as_interrupt, signals_deferred
from extcal_graph.markers import MarkerMap, box_marker_map, check_ids_in_dictionary
from extcal_graph.output_guard import checked_output_json
from extcal_graph.pipeline import RunResult, calibrate, observe
from extcal_graph.progress import Progress, expand_flags, stage, stream_totals
from extcal_graph.report.json_out import DepthBlocks, result_json, write_json_atomic
from extcal_graph.report.summary import summary_table

log = logging.getLogger("extcal_graph")


def conf_dir() -> str:
    """The Hydra configuration folder (conf/ in a checkout, _conf in a wheel)."""
    here = Path(__file__).resolve().parent
    for cand in (here.parent / "conf", here / "_conf"):
        if (cand / "config.yaml").is_file():
            return str(cand)
    raise RuntimeError("extcal-graph configuration folder not found (conf/)")


def load_markers(cfg: DictConfig) -> MarkerMap:
    """The marker map: a parquet, a TagSLAM tagslam.yaml (markers.body, default wand), or the
    built-in box."""
    path = cfg.markers.get("path")
    if path and str(path).endswith((".yaml", ".yml")):
        from extcal_graph.observations.tagslam import read_tagslam_body

        return read_tagslam_body(Path(path), str(cfg.markers.get("body") or "wand"))
    if path:
        from extcal_graph.markers import load_marker_map

        return load_marker_map(Path(path))
    return box_marker_map(float(cfg.markers.box_size_m), float(cfg.markers.tag_size_m))


def load_detections(cfg: DictConfig) -> list:
    """source=detections: the observations layer read from another tool's detections."""
    from extcal_graph.observations.detections import read_detection_observations

    return read_detection_observations(
        _source_path(cfg),
        cfg.source.get("intrinsics"),
        str(cfg.source.get("corners_image") or "auto"),
    )


SIM_LENSES = (LENS_PINHOLE, LENS_EQUIDISTANT)  # the lens models the renderer draws


def sim_lenses(value: object, n_cameras: int) -> list[str]:
    """sim.lens: one lens model for every camera or a list of one per camera; ConfigError else."""
    items = list(value) if isinstance(value, list | ListConfig | tuple) else [value] * n_cameras
    items = [str(v) for v in items]
    bad = [v for v in items if v not in SIM_LENSES]
    if bad or len(items) != n_cameras:
        problem = (
            f"sim.lens={bad[0]!r} is not a lens model"
            if bad
            else f"sim.lens lists {len(items)} lenses for {n_cameras} cameras"
        )
        raise ConfigError(
            None,
            problem,
            f"set sim.lens={' or '.join(SIM_LENSES)}, or a list of one per camera "
            "(docs/simulator.md)",
        )
    return items


def open_streams(cfg: DictConfig, marker_map: MarkerMap) -> tuple[list, dict, MarkerMap]:
    """The configured source's camera streams, what to record about the inputs and the marker
    map as the source states it (source=sim: with its realism preset's tag placement sigma)."""
    kind = cfg.source.kind
    if kind == "sim":
        from extcal_graph.sim.realism import REALISM_CHOICES, realism_preset, stated_marker_map
        from extcal_graph.sim.rig import default_rig
        from extcal_graph.sim.session import SimConfig, simulate_session

        name = str(OmegaConf.select(cfg, "sim.realism", default="real"))
        if name not in REALISM_CHOICES:
            choices = " or ".join(REALISM_CHOICES)
            raise ConfigError(
                None,
                f"sim.realism={name!r} is not a realism preset",
                f"set sim.realism={choices} (docs/simulator.md)",
            )
        rig = default_rig(marker_map, n_cameras=int(cfg.source.cameras), seed=int(cfg.source.seed))
        lenses = sim_lenses(OmegaConf.select(cfg, "sim.lens", default="pinhole"), len(rig.cameras))
        for cam, lens in zip(rig.cameras, lenses, strict=True):
            if lens == LENS_EQUIDISTANT:
                cam.intrinsics = fisheye_1080p()
        # Lazy: frames are drawn as they are read (the same frames, by seed), never all held.
        sim_cfg = SimConfig(
            n_frames=int(cfg.source.frames),
            seed=int(cfg.source.seed),
            lazy=True,
            realism=realism_preset(name),
        )
        session = simulate_session(marker_map, rig, sim_cfg)
        inputs = {
            "source": "sim",
            "seed": int(cfg.source.seed),
            "cameras": int(cfg.source.cameras),
            "realism": name,
            **({"lens": lenses} if any(x != LENS_PINHOLE for x in lenses) else {}),
        }
        return session.streams, inputs, stated_marker_map(marker_map, sim_cfg.realism)
    from extcal_graph.sources.discover import open_source

    path = _source_path(cfg)
    options = {
        k: v for k, v in OmegaConf.to_container(cfg.source).items() if k not in ("kind", "path")
    }
    return open_source(kind, path, **options), {"source": kind, "path": str(path)}, marker_map


def _source_path(cfg: DictConfig) -> str | list[str]:
    """source.path (a file, a folder or a list of them), or a usage error naming the key."""
    kind = cfg.source.kind
    path = cfg.source.get("path")
    if path in (None, "???"):
        raise ConfigError(None, f"source={kind} needs a path", f"add source.path=... for {kind}")
    return OmegaConf.to_container(path) if OmegaConf.is_config(path) else str(path)


def _fused_cloud(cfg, pcfg, run_result, marker_map, out: Path, extra: dict, stages):
    """The fused point cloud (PLY beside the JSON) and its consistency block, if enabled."""
    if not cfg.output.get("cloud", True):
        return None
    from extcal_graph.report.cloud import (
        CloudConfig,
        fused_cloud,
        marker_map_in_world,
        write_ply_atomic,
    )

    if all(o.verify_depth_m is None for o in run_result.observations):
        log.info("point cloud skipped: no camera has depth")
        why = "no camera has depth: the cloud step was skipped"
        extra["cloud"] = {"n_points": 0, "skipped": {o.name: "no depth map" for o in
                          run_result.observations}, "consistency": {"reason": why}}  # fmt: skip
        return None
    stages.begin("fusing the point cloud", "point cloud written")
    ccfg = CloudConfig(
        confidence_threshold=pcfg.calibration.depth_sampling.confidence_threshold,
        pixel_stride=int(cfg.output.get("cloud_pixel_stride", 2)),
    )
    with stage("fusing the point cloud"):
        pcd, extra["cloud"] = fused_cloud(
            run_result.observations,
            run_result.calibration.cameras,
            marker_map_in_world(run_result.blocks()[0], marker_map),
            ccfg,
        )
    if len(pcd):
        with signals_deferred():  # a signal held here is delivered after wrote(): listed
            ply = write_ply_atomic(pcd, out.with_name("cloud.ply"))
            stages.wrote(ply)
        extra["cloud"]["ply"] = ply.name
    else:
        stages.done("point cloud skipped (no valid depth)")
    return pcd


def _depth_blocks(cfg, pcfg, run_result: RunResult, marker_map: MarkerMap) -> DepthBlocks:
    """The per-camera depth blocks: what the depth changed (a depth-free solve, static object
    with depth.use=true), the seed's unit check, the seed's key names with output.legacy_keys
    (set by calibrate-extrinsics; docs/legacy-cli.md)."""
    from extcal_graph.depth_effect import depth_effects, unit_checks

    obs, result = run_result.observations, run_result.calibration
    effects = {}
    if pcfg.calibration.graph.use_depth and not pcfg.moving_target:
        with stage("solving again without depth (the depth's effect)"):
            effects = depth_effects(obs, marker_map, pcfg, result)
    return DepthBlocks(
        effects,
        unit_checks(obs, marker_map, result, run_result.world, pcfg.moving_target),
        depth_used=pcfg.calibration.graph.use_depth,
        legacy_keys=bool(cfg.output.get("legacy_keys", False)),
    )


def _import_ahead(cfg: DictConfig) -> threading.Thread:
    """Import the report's and the cloud's libraries (matplotlib, SciPy's KD-tree) in a
    background thread while the recording is read: OpenCV and numpy release the GIL, so on a
    second core the imports cost no wall time. Nothing here feeds a number."""
    names = []
    if cfg.output.get("html", True):
        names.append("extcal_graph.report.html")
    if cfg.output.get("cloud", True):
        names.append("scipy.spatial")

    def work() -> None:
        for name in names:
            try:
                importlib.import_module(name)
            except Exception:  # noqa: BLE001 - the main thread's own import reports it
                return

    thread = threading.Thread(target=work, name="extcal-import-ahead", daemon=True)
    thread.start()
    return thread


def run(cfg: DictConfig, stages: StageLog | None = None) -> int:
    stages = StageLog() if stages is None else stages  # what finished, for an interrupt
    t0 = time.perf_counter()
    check_config(cfg)  # every value typed and in range before any work
    ahead = _import_ahead(cfg) if cfg.source.kind != "detections" else None
    out = checked_output_json(cfg)
    stages.begin("loading the marker map", "marker map loaded")
    marker_map = load_markers(cfg)
    use_map_dictionary(cfg, marker_map)
    if cfg.source.kind != "detections":  # the tags are detected with detect.dictionary
        check_ids_in_dictionary(marker_map.faces, str(cfg.detect.dictionary), marker_map.source,
                                f"detect.dictionary={cfg.detect.dictionary}")  # fmt: skip
    pcfg = pipeline_config(cfg)
    if cfg.source.kind == "detections":  # the observations layer, read from a file
        stages.begin("reading the detections", "detections read")
        observations = load_detections(cfg)
        inputs = {"source": "detections", "path": str(cfg.source.path)}
        timings: dict = {}
        stages.begin(f"solving ({len(observations)} cameras)",
                     f"{len(observations)} cameras solved")  # fmt: skip
    else:  # image streams -> sync / detect / depth sampling -> the observations layer
        stages.begin("opening the recording", "recording opened")
        streams, inputs, marker_map = open_streams(cfg, marker_map)
        stages.begin(f"reading, detecting and solving ({len(streams)} cameras)",
                     f"{len(streams)} cameras read, detected and solved")  # fmt: skip
        totals = stream_totals(streams, pcfg.collect.max_frames)
        t_obs = time.perf_counter()
        with Progress("reading + detecting", totals) as progress:
            observations = observe(streams, pcfg, progress, marker_map)
        del streams  # readers (a simulator's per-camera models) are not needed past here
        timings = {"read_detect": time.perf_counter() - t_obs}
    if ahead is not None:
        ahead.join()  # imports finish before the solve (no import racing the solver's)
    # one path from the observations on: graph -> ground -> gates
    run_result = calibrate(observations, marker_map, pcfg)
    run_result.timings_s = {**timings, **run_result.timings_s}
    inputs["markers"] = str(cfg.markers.get("path") or "built-in box")
    inputs["frames"] = {o.name: o.n_frames_read for o in run_result.observations}
    checks = run_checks(run_result.observations, marker_map, run_result.calibration,
                        run_result.gates, pcfg.moving_target, pcfg.collect.use_depth,
                        pcfg.calibration.graph.refine_tag_poses,
                        pcfg.calibration.consider)  # fmt: skip
    world, extra = run_result.blocks()
    pcd = _fused_cloud(cfg, pcfg, run_result, marker_map, out, extra, stages)
    doc = result_json(
        run_result.calibration, run_result.gates, inputs, world=world, extra=extra,
        depth_blocks=_depth_blocks(cfg, pcfg, run_result, marker_map), checks=checks,
        observations=run_result.observations,
    )  # fmt: skip
    doc["timings_s"] = {**run_result.timings_s, "total": time.perf_counter() - t0}
    stages.begin("writing the result", "result written")
    with signals_deferred():  # the JSON is written whole or not at all
        path = write_json_atomic(doc, out)
        stages.wrote(path)
    if cfg.output.get("html", True):
        from extcal_graph.report.html import write_report

        stages.begin("writing the report", "report written")
        with stage("writing the report"), signals_deferred():
            page = write_report(
                doc,
                run_result,
                marker_map,
                out.parent,
                pcfg.gates,
                confidence_threshold=pcfg.calibration.depth_sampling.confidence_threshold,
            )
            stages.wrote(page)
    if pcd is not None:
        from extcal_graph.report.cloud import show_preview

        show_preview(pcd, bool(cfg.output.get("preview", False)))
    warned = [c.message for c in checks if not c.fails_gate]
    print(summary_table(run_result.calibration, run_result.gates, warned))
    worst = doc.get("cloud", {}).get("consistency", {}).get("max_median_nn_mm")
    if worst is not None:
        print(f"cloud: worst camera pair {worst:.2f} mm (median nearest neighbour on the object)")
    print(f"result: {path}")
    return int(ExitCode.OK if run_result.all_passed else ExitCode.GATE_FAILED)


def run_guarded(cfg: DictConfig) -> int:
    """run() as a command runs it: SIGTERM ends the run like Ctrl-C; a user mistake or an
    interrupt becomes a message (what finished, for an interrupt) and its exit code."""
    stages = StageLog()
    try:
        with signals_as_interrupt():
            try:
                return run(cfg, stages)
            except KeyboardInterrupt as exc:  # inside: more signals now are ignored
                print(stages.interrupted_message(exc), file=sys.stderr)
                return int(ExitCode.INTERRUPTED)
    except InputError as exc:
        print(f"error: {exc.message}", file=sys.stderr)
        return int(exc.exit_code)
    except PermissionError as exc:  # a reader that did not name it: still the user's files
        if exc.filename is None:
            raise
        print(f"error: {permission_denied(exc.filename).message}", file=sys.stderr)
        return int(ExitCode.INPUT)


@hydra.main(version_base="1.3", config_path=conf_dir(), config_name="config")
def _hydra_main(cfg: DictConfig) -> None:
    if cfg.get("debug"):
        logging.getLogger("extcal_graph").setLevel(logging.DEBUG)
    code = run_guarded(cfg)
    if code and not HydraConfig.get().mode.name == "MULTIRUN":
        sys.exit(code)


def main() -> None:
    sys.argv[1:] = expand_flags(sys.argv[1:])
    try:
        check_overrides(sys.argv[1:])  # Hydra's parse errors, with the quoted form to type
    except ConfigError as exc:
        print(f"error: {exc.message}", file=sys.stderr)
        sys.exit(int(exc.exit_code))
    _hydra_main()


if __name__ == "__main__":
    main()
