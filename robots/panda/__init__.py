"""The Franka Emika Panda: its configuration (model file, frames, limits, rest posture)."""

from robots.panda.config import PandaConfig, default_urdf_path

__all__ = ["PandaConfig", "default_urdf_path"]
