"""Offscreen renders of a LIBERO scene: geom-id segmentation and RGB, in the raw (stored) frame.

The segmentation pass is ours rather than robosuite's `sim.render(segmentation=True)`: under
numpy 2 robosuite toggles the wrong render flag (see mjbytes) and gets an image with no ids,
and its decoding loops in Python over the scene per frame. Here the flags are set through a
correct byte view, lighting effects that cannot change ids (shadows, reflections, skybox) are
off for the pass, and the id image is decoded with one table lookup.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from annotate.sim.libero.mjbytes import RND_IDCOLOR, RND_REFLECTION, RND_SEGMENT, RND_SHADOW, RND_SKYBOX, byte_view

if TYPE_CHECKING:
    from annotate.sim.libero.scene import LiberoScene

_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)


class Renderer:
    """Renders one camera of a scene at one square size."""

    def __init__(self, scene: "LiberoScene", camera: str, size: int) -> None:
        self.scene = scene
        self.camera_name = camera
        self.camera_id = scene.sim.model.camera_name2id(camera)
        self.size = size
        ctx = scene.context
        self.ctx = ctx
        self.flags = byte_view(ctx.scn.flags)
        self.viewport = mujoco.MjrRect(0, 0, size, size)
        self._rgb = np.empty((size, size, 3), dtype=np.uint8)
        ctx.gl_ctx.make_current()
        if size > ctx.con.offWidth or size > ctx.con.offHeight:
            ctx.update_offscreen_size(max(size, ctx.con.offWidth), max(size, ctx.con.offHeight))

    def _draw(self, segmentation: bool) -> np.ndarray:
        ctx = self.ctx
        ctx.gl_ctx.make_current()
        ctx.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        ctx.cam.fixedcamid = self.camera_id
        mujoco.mjv_updateScene(self.scene.model, self.scene.data, ctx.vopt, ctx.pert, ctx.cam,
                               mujoco.mjtCatBit.mjCAT_ALL, ctx.scn)
        saved = self.flags.copy()
        if segmentation:
            self.flags[[RND_SHADOW, RND_REFLECTION, RND_SKYBOX]] = 0
            self.flags[[RND_SEGMENT, RND_IDCOLOR]] = 1
        try:
            mujoco.mjr_render(self.viewport, ctx.scn, ctx.con)
        finally:
            self.flags[:] = saved
        mujoco.mjr_readPixels(self._rgb, None, self.viewport, ctx.con)
        return self._rgb

    def bare_segmentation(self) -> np.ndarray:
        """The id-colour render only, undecoded: the baseline cost of a segmentation frame."""
        return self._draw(segmentation=True)

    def geom_ids(self) -> np.ndarray:
        """(size, size) int32 MuJoCo geom id per pixel, -1 where no geom (raw frame)."""
        rgb = self._draw(segmentation=True).astype(np.int32)
        seg = rgb[..., 0] | (rgb[..., 1] << 8) | (rgb[..., 2] << 16)  # segid + 1, 0 = background
        scn = self.ctx.scn
        n = scn.ngeom
        table = np.full(n + 1, -1, dtype=np.int32)
        for i in range(n):
            g = scn.geoms[i]
            if g.objtype == _GEOM:
                table[g.segid + 1] = g.objid
        seg[seg > n] = 0
        return table[seg]

    def rgb(self) -> np.ndarray:
        """(size, size, 3) uint8 colour image in the raw frame (a copy)."""
        return self._draw(segmentation=False).copy()
