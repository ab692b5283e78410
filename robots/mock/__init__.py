"""A kinematic mock arm: integrates the commanded joint velocities, no physics.

    config.py  MockConfig      driver.py  MockDriver

For tests and the multi-robot benchmark: one step costs a few microseconds.
"""
