"""Test-wide set-up: headless MuJoCo rendering through EGL unless the caller chose a backend."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
