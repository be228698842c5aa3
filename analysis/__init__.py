"""Tables and figures from run directories (reading files only), and `heading`, which walks the
native environment to measure the heading drift of straight walking (reports/fidelity_drift.md)."""
