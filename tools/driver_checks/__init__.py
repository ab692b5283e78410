"""The driver conformance kit's pieces (`cascade driver-check`, tools/driver_check.py runs them):

    result.py     the record every check returns, and the report's formats
    probe.py      the kit's side of the wire: states, faults, queries, commands as one sender
    passive.py    description, liveliness, states: what a driver shows without being commanded
    lifecycle.py  driver/mode: wrong transitions refused, deactivate / recover / activate
    motion.py     commands that move one joint a little: direction, v_max, silence, gripper
    refusals.py   commands the driver must refuse (wrong length, NaN, stale) and their faults
"""
