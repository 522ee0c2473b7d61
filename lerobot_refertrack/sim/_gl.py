"""Picks MuJoCo's offscreen GL backend before mujoco is imported: EGL (headless, Mesa on CPU), else OSMesa.

An explicit ``MUJOCO_GL`` in the environment wins. MuJoCo reads it once, at import.
"""

import ctypes.util
import os

if "MUJOCO_GL" not in os.environ:
    os.environ["MUJOCO_GL"] = "egl" if ctypes.util.find_library("EGL") else "osmesa"
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
