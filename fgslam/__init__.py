"""fgslam: RGB-only 3D Gaussian Splatting SLAM around a GTSAM factor graph.

The Python API (each name is imported when first used, so `import fgslam` alone loads neither torch nor numba):

    import fgslam
    cfg = fgslam.load_config("tum", ["data.path=/data/rgbd_dataset_freiburg1_rpy"])   # configs/tum.yaml + overrides
    run_dir = fgslam.run(cfg)                          # `fgslam run`: trajectory, map, metrics in a run directory
    run = fgslam.RunDir(run_dir)
    timestamps, poses = run.read_trajectory()          # camera-to-world 4x4 per frame
    for result in fgslam.stream(cfg, fgslam.open_dataset(cfg["data"]["path"])):   # a pose per frame, as tracked
        print(result.index, result.pose[:3, 3])

- `load_config(name_or_path, overrides)`: a dataset config over `configs/base.yaml`, checked key by key.
- `run(cfg, plugins=...)`: the whole pipeline into `cfg["out"]`; returns the run directory.
- `stream(cfg, source)`: the same run one frame at a time (a dataset, an iterator of images, a camera).
- `open_dataset(path)`: any supported layout (TUM, Replica, ScanNet, KITTI, EuRoC, ROS bags, folders, videos).
- `RunDir(folder)`: a run directory's files by name, and readers for the structured ones.
- `GraphPlugin`, `RunView`, `KeyframeView`: a plug-in's own factors in every problem the run solves
  (README "Extending the graph").
- `FgslamError`: the base of every error that means bad input (the CLI exits 2 on it).

OpenMP threads (torch's and numba's pools) wait passively unless the environment says otherwise: by
default an idle pool spins, and two pools spinning on two cores starve each other's work. With the
default spin, a rasterizer step beside a busy process took 1.99 s against 0.37 s passive on 2 cores
(`python -m bench.omp_wait --busy`, 2026-12-17, other work running). It only takes effect when fgslam
is imported before torch or numba.
"""
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_API = {
    "load_config": "fgslam.config", "run": "fgslam.pipeline", "stream": "fgslam.live.run",
    "open_dataset": "fgslam.data", "RunDir": "fgslam.rundir", "FgslamError": "fgslam.errors",
    "GraphPlugin": "fgslam.plugins", "RunView": "fgslam.plugins", "KeyframeView": "fgslam.plugins",
}
__all__ = [*_API, "package_version"]


def __getattr__(name: str):
    """The API's names, each imported from its module when first used."""
    if name in _API:
        from importlib import import_module
        return getattr(import_module(_API[name]), name)
    raise AttributeError(f"module 'fgslam' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)


def package_version() -> str:
    """The installed distribution's version (what `pip show fgslam` says)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("fgslam")
    except PackageNotFoundError:
        return "unknown (not installed: run `make install` or `pip install .`)"
