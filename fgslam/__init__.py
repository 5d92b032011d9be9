"""fgslam: RGB-only 3D Gaussian Splatting SLAM around a GTSAM factor graph."""


def package_version() -> str:
    """The installed distribution's version (what `pip show fgslam` says)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("fgslam")
    except PackageNotFoundError:
        return "unknown (not installed: run `make install` or `pip install .`)"
