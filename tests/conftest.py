"""Test-wide set-up: headless MuJoCo rendering through EGL unless the caller chose a backend."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
# The pipeline's small matrix products run slower with OpenBLAS threads fighting over 2 cores.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
