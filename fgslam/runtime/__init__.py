"""The process around a run: memory (`heap`), per-frame time and memory (`profiling`), signals
(`stop`), atomic file writes (`files`), where the weights are (`weights`)."""
