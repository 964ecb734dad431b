"""Offscreen pictures of a model (``binary-hands screenshot --model``): MuJoCo's renderer, a PNG
encoded with the standard library only (no imaging dependency); the caller writes it."""

from __future__ import annotations

import numpy as np

__all__ = ["render_model_png", "render_pixels", "png_bytes"]


def render_model_png(xml: str, assets: dict[str, bytes] | None = None, width: int = 960, height: int = 720,
                     keyframe: int = 0) -> bytes:
    """PNG bytes of a model rendered offscreen at keyframe ``keyframe`` (visual geoms and floor only).

    ``xml``: MJCF text; ``assets``: the files it includes by name (a ``scene_<id>.xml``'s
    ``sim_<id>.xml``), given as the bytes that were checked, never read again from disk. Needs an
    offscreen OpenGL: set ``MUJOCO_GL=egl`` (or ``osmesa``) before mujoco is imported.
    """
    import mujoco

    model = mujoco.MjModel.from_xml_string(xml, assets or {})
    return png_bytes(render_pixels(model, width, height, keyframe))


def render_pixels(model, width: int = 960, height: int = 720, keyframe: int = 0, qpos=None,
                  azimuth: float = 135.0, elevation: float = -25.0) -> np.ndarray:
    """``(height, width, 3)`` RGB pixels of a compiled model at keyframe ``keyframe`` or at ``qpos``
    (MuJoCo's order), visual geoms and floor only, the camera framing the hand."""
    import mujoco

    d = mujoco.MjData(model)
    if qpos is not None:
        d.qpos[:] = qpos
    elif model.nkey:
        mujoco.mj_resetDataKeyframe(model, d, keyframe)
    mujoco.mj_forward(model, d)
    model.vis.global_.offwidth, model.vis.global_.offheight = max(width, 640), max(height, 480)
    with mujoco.Renderer(model, height, width) as r:
        cam = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model, cam)
        # Frame the hand, not the floor: every body frame is the world frame at the reference, so
        # the hand's extent is that of its visual geoms (their centres padded by their bounds).
        vis = np.flatnonzero(model.geom_group == 2)
        if vis.size:
            pad = model.geom_rbound[vis, None]
            lo, hi = (d.geom_xpos[vis] - pad).min(axis=0), (d.geom_xpos[vis] + pad).max(axis=0)
            cam.lookat[:] = 0.5 * (lo + hi)
            cam.distance = 0.9 * float(np.linalg.norm(hi - lo))
        cam.azimuth, cam.elevation = azimuth, elevation
        opt = mujoco.MjvOption()
        opt.geomgroup[:] = 0
        opt.geomgroup[0] = opt.geomgroup[2] = 1  # floor and visual geoms
        r.update_scene(d, cam, opt)
        return r.render()


def png_bytes(img: np.ndarray) -> bytes:
    """PNG bytes of ``(h, w, 3)`` uint8 pixels (standard library only)."""
    import struct
    import zlib

    h, w, _ = img.shape
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))
