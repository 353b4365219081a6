"""Pure logic of the planner (thesis 3.4.4): interpolation, orientation, the plan and its checks; NumPy, no I/O."""
