"""fgslam: RGB-only 3D Gaussian Splatting SLAM around a GTSAM factor graph.

OpenMP threads (torch's and numba's pools) wait passively unless the environment says otherwise: by
default an idle pool spins, and two pools spinning on two cores starve each other's work. With the
default spin, a rasterizer step beside a busy process took 1.99 s against 0.37 s passive on 2 cores
(`python -m bench.omp_wait --busy`, 2026-12-17, other work running). It only takes effect when fgslam
is imported before torch or numba.

`fgslam.stream(cfg, source)` is the per-frame Python API (fgslam/live.py): a pose for each frame as soon as it is
tracked, from a dataset, a camera or any iterator of frames; `fgslam.pipeline.run(cfg)` is `fgslam run`.
"""
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__all__ = ["package_version", "stream"]


def __getattr__(name: str):
    """`fgslam.stream`, imported when first used: `import fgslam` alone loads neither torch nor numba."""
    if name == "stream":
        from fgslam.live import stream
        return stream
    raise AttributeError(f"module 'fgslam' has no attribute {name!r}")


def package_version() -> str:
    """The installed distribution's version (what `pip show fgslam` says)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("fgslam")
    except PackageNotFoundError:
        return "unknown (not installed: run `make install` or `pip install .`)"
