"""Live use: `fgslam.stream` (`run`), its frame sources (`sources`) and realtime pacing (`realtime`)."""
