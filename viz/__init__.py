"""Recording (Rerun), reading recordings back, and static plots. Only this package imports rerun."""
