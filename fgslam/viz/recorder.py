"""What a run shows in its rerun recording (`viz.rerun`), read from the run's own state: at each keyframe the
camera, the keyframe trajectory, the graph's edges and the stage timings; after each mapping step the keyframe's
maps and the Gaussians; at the end the whole trajectory beside the GT aligned onto it."""
from __future__ import annotations

import torch

from fgslam.eval.trajectory import gt_positions_on
from fgslam.viz.recording import RerunLogger, make_logger, most_opaque


class Recorder:
    """`logger` fed from the run's objects; `timings()` gives the run's stage totals (fgslam/runtime/profiling.py)."""

    def __init__(self, logger: RerunLogger, timings):
        self.logger, self.timings = logger, timings

    def keyframe_added(self, frame, graph, loops) -> None:
        """`frame` has just become the graph's newest keyframe; `loops`: the backend's loop pairs."""
        centres = graph.poses[:, :3, 3]
        self.logger.frame(frame.index, graph.keyframes[-1].pose, frame.image)
        self.logger.trajectory(frame.index, centres)
        self.logger.graph(frame.index, centres, sorted(graph.edges), loops)
        self.logger.timings(frame.index, self.timings())

    def keyframe_mapped(self, kf, fused, mapper, pose) -> None:
        """Keyframe `kf` mapped at `pose` from its proxy depth `fused` (from the thread that owns the mapper)."""
        self.logger.keyframe(kf.frame, kf.image, fused, fused.mono_depth)
        with torch.no_grad():       # only the rows the recording keeps are copied and coloured
            opacities = torch.sigmoid(mapper.model.params["opacity_logits"]).numpy()
            rows = torch.from_numpy(most_opaque(opacities, self.logger.max_points))
            g = mapper.model.activated(rows)
            gaussians = [t.numpy() for t in (g.means, g.scales, g.quats, g.opacities)]
            colors = mapper.model.colors(torch.from_numpy(pose[:3, 3]).float(), rows=rows).numpy()
        self.logger.map(kf.frame, *gaussians, colors)

    def final(self, result, dataset) -> None:
        """The whole trajectory (`TrackingResult`) and the GT aligned onto it at the last frame; closes."""
        last = len(dataset) - 1
        gt = gt_positions_on((result.timestamps, result.poses), dataset.timestamps, dataset.gt_poses())
        self.logger.trajectory(last, result.poses[:, :3, 3], gt)
        self.logger.timings(last, self.timings())
        self.close()

    def close(self) -> None:
        self.logger.close()


def make_recorder(cfg: dict, run_dir, camera, timings) -> Recorder | None:
    """The run's recorder; None with `viz.rerun: off`."""
    logger = make_logger(cfg, run_dir, camera)
    return None if logger is None else Recorder(logger, timings)
