"""Looking at a run: the rerun recording a session writes (`recording`), rerun's desktop viewer opened on
it (`desktop`), and the browser viewer of a finished run's map, trajectory and keyframes (`web`)."""
from fgslam.viz.recording import RerunLogger, entity_row_counts, make_logger

__all__ = ["RerunLogger", "entity_row_counts", "make_logger"]
