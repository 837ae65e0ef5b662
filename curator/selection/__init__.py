"""Which frames to label: the ``select`` stage's rules (thresholds on u / entropy / disagreement,
random frames, spread over places), budgets, frame gaps and labeling rounds."""
