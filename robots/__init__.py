"""Robots: the driver protocol every driver speaks, the drivers (PyBullet Panda, hardware),
robot models with Pinocchio kinematics, and task scenes."""
