"""Intrinsics nobody gave (`data.intrinsics: auto`, or a folder or video without `camera.yaml`): the focal
length estimated from the opening frames' flow before the run starts (and `tracking.refine_intrinsics`: a
given focal length refined the same way).

The opening frames are tracked by the frontend alone (no prior, no backend) until `KEYFRAMES` keyframes
exist. For a guessed camera the focal length under which their flow is best a pure rotation is the start
(`rotation_only_focal`: closed form per edge, so no local minimum). Then, up to `MAX_ROUNDS` times, the frames
are tracked again at the latest estimate (a focal length far off bends the geometry that seeds each edge's
flow) and the profile search (`estimate_focal`) re-solves their graph over the focal length, until a round
moves it by under 2%. The principal point stays at the image centre and no distortion is estimated. Where
the footage does not determine the focal length (too little rotation: a straight drive), the run keeps its
starting value, warns, and says so in `run_info.json`.
"""
from __future__ import annotations

import dataclasses
import math
import time

from fgslam.console import LOG, stage
from fgslam.data import dataset_from_config, read_ahead
from fgslam.data.settings import DataSettings
from fgslam.settings import settings_from
from fgslam.tracking.focal import estimate_focal, rotation_only_focal
from fgslam.tracking.settings import TrackerSettings
from fgslam.tracking.tracker import Tracker

KEYFRAMES = 12          # keyframes of the opening graph: the warm-up's 8 and a few more (more parallax, more rotation)
MAX_FRAMES = 300        # frames tracked at most to collect them (slow footage)
WIDE = (0.4, 2.5)       # where `rotation_only_focal` looks, relative to the guess of `auto`
FIRST = ((0.5, 2.0), math.log(1.1))     # the first profile search of `auto`: bounds relative to its start, log step
NARROW = ((0.85, 1.18), math.log(1.05))  # each later one (and the first of `tracking.refine_intrinsics`)
MAX_ROUNDS = 4          # profile searches, each on the opening frames tracked again at the latest estimate
CONVERGED = 0.02        # a round that moves the focal length by less than this (log) ends the search


def needs_estimate(cfg: dict, dataset) -> bool:
    return dataset.camera.estimated or settings_from(cfg["tracking"], TrackerSettings, "tracking").refine_intrinsics


def estimate_intrinsics(cfg: dict, dataset, flow=None, progress: bool = False):
    """(the dataset seen through the estimated native camera, the record `run_info.json` keeps). `dataset`'s
    camera is the guess of `auto` or, with `tracking.refine_intrinsics`, the given calibration."""
    from fgslam.flow import make_flow_from_config

    since = time.perf_counter()
    settings = settings_from(cfg["tracking"], TrackerSettings, "tracking")
    flow = flow if flow is not None else make_flow_from_config(settings, device=cfg["device"])
    scale, rounds, kept, why, frames, keyframes, converged = 1.0, [], None, "", 0, 0, False
    with stage("estimating the focal length", progress):
        if dataset.camera.estimated:
            scale, frames, keyframes = _rotation_start(dataset, settings, flow, rounds)
        for search in [FIRST if dataset.camera.estimated else NARROW] + [NARROW] * (MAX_ROUNDS - 1):
            estimate, frames, keyframes = _search(dataset, scale, search, settings, flow, rounds)
            if estimate is None:
                why = f"only {keyframes} keyframes in the first {frames} frames (too little motion)"
                break
            if estimate.at_bound:               # the walk goes on from the bound, tracked again there
                scale *= estimate.scale
                why = estimate.reason
                continue
            if not estimate.determined:
                why = estimate.reason
                break
            why = ""
            scale *= estimate.scale
            kept = (scale, estimate.uncertainty)         # the latest determined round's
            converged = abs(math.log(estimate.scale)) <= CONVERGED
            if converged:
                break
    start = dataset.native_camera
    native = dataclasses.replace(start.with_focal_scale(kept[0] if kept else 1.0), estimated=False)
    if kept is None:
        LOG.warning("the footage does not determine the focal length (%s): the run keeps fx = fy = %.1f px of the "
                    "native frames (%s)", why, native.fx, "a guess" if start.estimated else "as given")
    elif why:
        LOG.warning("the refining focal-length search did not converge (%s): the run keeps the first round's "
                    "fx = fy = %.1f px", why, native.fx)
    record = {
        "source": ("auto" if start.estimated else "refined") if kept else ("guessed" if start.estimated else "given"),
        "native": [native.fx, native.fy, native.cx, native.cy],
        "start_native": [start.fx, start.fy, start.cx, start.cy],
        "estimated": ["fx=fy"],        # the principal point stays where it started, no distortion is estimated
        "determined": kept is not None,
        "converged": converged,
        "uncertainty": kept[1] if kept else None,
        "reason": why,
        "frames": frames, "keyframes": keyframes, "rounds": rounds,
        "seconds": time.perf_counter() - since,
    }
    return dataset.with_native_camera(native), record


def _rotation_start(dataset, settings: TrackerSettings, flow, rounds: list):
    """The profile's starting scale for a guessed camera: the opening graph tracked at the guess, and the focal
    length under which its flow is best a pure rotation (`rotation_only_focal`); (scale, frames, keyframes)."""
    graph, frames = _opening_graph(dataset, dataset.camera.intrinsics, settings, flow)
    if len(graph.keyframes) < 3:
        return 1.0, frames, len(graph.keyframes)
    scale = rotation_only_focal(graph, WIDE)
    rounds.append({"start_fx": dataset.camera.fx, "rotation_only_scale": scale})
    LOG.info("focal length as a pure rotation explains the flow: %.1f px -> %.1f px", dataset.camera.fx,
             dataset.camera.fx * scale)
    return scale, frames, len(graph.keyframes)


def _search(dataset, scale: float, bounds, settings: TrackerSettings, flow, rounds: list):
    """One round: the opening graph tracked at `scale` x the dataset's focal length, and the profile search
    over it within `bounds` (appended to `rounds`); (estimate or None under 3 keyframes, frames, keyframes)."""
    camera = dataset.camera.with_focal_scale(scale)
    graph, frames = _opening_graph(dataset, camera.intrinsics, settings, flow)
    if len(graph.keyframes) < 3:
        return None, frames, len(graph.keyframes)
    window = Tracker(camera.intrinsics, settings, flow).window_optimizer.settings
    estimate = estimate_focal(graph, window, settings.warmup_iterations, *bounds)
    rounds.append({"start_fx": camera.fx, **estimate.as_dict()})
    LOG.info("focal length search: %.1f px -> %.1f px (+-%.1f%%, %s)", camera.fx, camera.fx * estimate.scale,
             100 * estimate.uncertainty, "determined" if estimate.determined else estimate.reason)
    return estimate, frames, len(graph.keyframes)


def given_record(dataset) -> dict:
    c = dataset.native_camera
    return {"source": "given", "native": [c.fx, c.fy, c.cx, c.cy], "determined": True}


def _opening_graph(dataset, intrinsics, settings: TrackerSettings, flow):
    """The keyframe graph of the opening frames, tracked at `intrinsics`: (graph, frames read)."""
    tracker = Tracker(intrinsics, settings, flow)
    frames = 0
    for frame in read_ahead(dataset, range(min(len(dataset), MAX_FRAMES))):
        tracker.track(frame)
        frames += 1
        if len(tracker.graph.keyframes) >= KEYFRAMES:
            break
    return tracker.graph, frames


def calibrate(cfg: dict, dataset, flow=None, progress: bool = False):
    """(dataset, record): `dataset` through the intrinsics the run uses, estimated where `needs_estimate`,
    and what `run_info.json` says of them."""
    if not needs_estimate(cfg, dataset):
        return dataset, given_record(dataset)
    return estimate_intrinsics(cfg, dataset, flow, progress)


def calibrated_dataset(cfg: dict, progress: bool = False):
    """(dataset, record) of `fgslam run`: the dataset of `cfg` through the intrinsics the run uses, which are
    written into `cfg` (`write_intrinsics`) where they were estimated or refined.

    With a rolling-shutter readout (`data.rolling_shutter` > 0) the raw frames' flow is bent by it: on TUM
    fr1/rpy refining the calibration on raw frames moves the focal length by +13%, on the rectified frames by
    +2%. Rectification needs intrinsics, so `auto` estimates them on the raw frames first, then refines them
    on the frames rectified through that estimate; a given calibration is refined on rectified frames."""
    raw = dataset_from_config(cfg, rectify=False)
    if not needs_estimate(cfg, raw):
        return dataset_from_config(cfg), given_record(raw)
    first = None
    if raw.camera.estimated:
        _, first = estimate_intrinsics(cfg, raw, progress=progress)
        write_intrinsics(cfg, first, raw.distortion)
        if not (settings_from(cfg["data"], DataSettings, "data").rolling_shutter > 0 and first["determined"]):
            return dataset_from_config(cfg), first
        cfg["tracking"]["refine_intrinsics"] = True
    _, record = estimate_intrinsics(cfg, dataset_from_config(cfg), progress=progress)
    if first is not None:       # the estimate from nothing given, refined (or, where that fails, as it was)
        record = ({**record, "source": "auto", "start_native": first["start_native"], "raw_frames": first}
                  if record["determined"] else {**first, "rectified_frames": record})
    write_intrinsics(cfg, record, raw.distortion)
    return dataset_from_config(cfg), record


def write_intrinsics(cfg: dict, record: dict, distortion) -> None:
    """Write the native intrinsics the run uses into `cfg` (in place; `config.yaml`: evaluation and export
    reopen the dataset through them), refinement off: they are now the calibration. Given intrinsics replace
    a dataset's own calibration whole, so its lens `distortion` (a `Distortion`, or None) is written with them."""
    cfg["data"]["intrinsics"] = [round(float(v), 4) for v in record["native"]]
    if distortion is not None:
        cfg["data"]["distortion"] = [float(v) for v in distortion.coefficients]
        cfg["data"]["camera_model"] = distortion.model
    cfg["tracking"]["refine_intrinsics"] = False
