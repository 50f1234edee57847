"""Test-wide settings: offscreen rendering, no hub downloads."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ.setdefault("CI", "1")  # no progress bars in test output
