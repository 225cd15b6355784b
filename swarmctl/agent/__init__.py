"""The per-drone runtime: state machine, control loop, failsafes (issue 6)."""
