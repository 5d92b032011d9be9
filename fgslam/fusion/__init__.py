"""Confidence fusion, the method's core: multi-view consistency counts (`consistency`), the mono prior
aligned to the multi-view depth (`align`), and the per-pixel weighted proxy depth with its baselines (`fuse`)."""
