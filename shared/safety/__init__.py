"""The checks every setpoint of an arm passes (thesis 3.5): the setpoint guard and the port constraint.

The robot gateway judges each tick's setpoint with them; the planner judges a whole trajectory with the same
objects before anything moves, so both refuse the same setpoints for the same reasons.
"""
