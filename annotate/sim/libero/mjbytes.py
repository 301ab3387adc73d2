"""Correct views of MuJoCo's byte arrays under numpy 2.

The mujoco 2.3.7 bindings (the version LIBERO needs) were built against numpy 1; under numpy 2
they return every `mjtByte` array (MjvScene.flags, MjvOption.geomgroup, MjvOption.flags, ...)
as a view with stride 0, so `scene.flags[7] = 1` silently writes element 0 and every read shows
element 0 repeated. robosuite relies on such writes: its segmentation render toggles
scene.flags[SEGMENT] (which instead switches shadows) and its `render_collision_mesh=False`
sets vopt.geomgroup[0] (which the later geomgroup[1] write overwrites), so collision meshes are
drawn over the visual ones and segmentation comes back empty. Here we address the same memory
through ctypes with the right stride, and restore robosuite's intended render options.
"""

from __future__ import annotations

import ctypes

import numpy as np

# mjtRndFlag indices (MuJoCo 2.3.7).
RND_SHADOW, RND_REFLECTION, RND_SKYBOX, RND_SEGMENT, RND_IDCOLOR = 0, 2, 4, 7, 8
VISUAL_GROUP, COLLISION_GROUP = 1, 0


def byte_view(broken: np.ndarray) -> np.ndarray:
    """A writable uint8 view with stride 1 over the memory a (possibly stride-0) binding array names."""
    if broken.dtype != np.uint8 or broken.ndim != 1:
        raise TypeError(f"expected a 1-D uint8 MuJoCo array, got {broken.dtype} with shape {broken.shape}")
    address = broken.__array_interface__["data"][0]
    return np.ctypeslib.as_array((ctypes.c_uint8 * broken.shape[0]).from_address(address))


def show_visual_geoms_only(vopt: object) -> None:
    """What robosuite's render_collision_mesh=False, render_visual_mesh=True mean to do."""
    groups = byte_view(vopt.geomgroup)  # type: ignore[attr-defined]
    groups[COLLISION_GROUP] = 0
    groups[VISUAL_GROUP] = 1
