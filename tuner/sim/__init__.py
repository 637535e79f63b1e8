"""The simulated card: scans, ground-truth surfaces, scenarios and the simulated stage."""
