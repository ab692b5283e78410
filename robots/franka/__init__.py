"""A Franka Research 3 through franky-control / libfranka, as a hardware driver.

    config.py  FrankaConfig      description.py  describe (URDF + TCP, limits)      driver.py  FrankaDriver
    fr3.py     the FR3's documented limits (franky reports the Panda's)
    connect.py connecting through franky, its errors      hand.py  the Franka Hand's thread

Tested against franky-sim (a MuJoCo FR3 speaking libfranka's protocol, `cascade franka-sim`);
running it on a real arm: docs/hardware.md. Nothing is imported here, so the config loads
without franky.
"""
