"""Offscreen depth + instance rendering of worlds with pyrender (EGL or OSMesa, on the CPU).

One pass gives both images. Each world is drawn as a few merged meshes (one per 10 m
tile, plus the unbounded planes) whose vertex colours encode the instance id (red = low
byte, green = high byte) and are drawn flat, without lighting, into a single-sampled
framebuffer: pyrender's default 4x multisampling would blend id colours at edges and shift
depth against a segmentation render. Tiles that lie wholly beyond the far plane or outside the view are
hidden. Depth is metres along the optical axis; the far plane is `max_depth_m`, and pixels
where nothing lies in range get depth = `max_depth_m` and id 0 (a valid "free up to the
sensor range" reading, as a depth camera looking at open space reports its maximum).

Camera poses are 4x4 camera-to-world matrices in the optical convention (x right, y down,
z forward), the one the intrinsics use.
"""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Any

import numpy as np

from depthkit.errors import InputError
from depthkit.geometry import Intrinsics
from depthkit.sim.world import World

__all__ = ["GL_FROM_CV", "SYSTEM_PACKAGES", "OpenGLUnavailableError", "Renderer", "id_colors", "import_pyrender"]

SYSTEM_PACKAGES = {
    "egl": "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri",
    "osmesa": "apt-get install libosmesa6 (and pip install 'PyOpenGL>=3.1.5')",
}
GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # optical (x right, y down, z fwd) -> OpenGL camera axes
TILE_M = 10.0


class OpenGLUnavailableError(InputError):
    """No offscreen OpenGL context can be made; the message names the system packages."""


def import_pyrender(backend: str = "egl") -> Any:
    """Import pyrender for `backend` ("egl" or "osmesa"), patching numpy 2's missing ``np.infty``."""
    if backend not in SYSTEM_PACKAGES:
        raise InputError(f"unknown render backend {backend!r} (choose egl or osmesa)")
    current = os.environ.get("PYOPENGL_PLATFORM")
    if "OpenGL.platform" in sys.modules and current not in (None, backend):
        raise OpenGLUnavailableError(
            f"OpenGL is already loaded for PYOPENGL_PLATFORM={current}; run again with PYOPENGL_PLATFORM={backend}"
        )
    os.environ["PYOPENGL_PLATFORM"] = backend
    if not hasattr(np, "infty"):
        np.infty = np.inf  # type: ignore[attr-defined]
    try:
        import pyrender
    except Exception as exc:
        raise OpenGLUnavailableError(
            f"cannot load OpenGL for the {backend} backend ({type(exc).__name__}: {exc}); "
            f"install the system packages: {SYSTEM_PACKAGES[backend]}"
        ) from None
    return pyrender


def id_colors(ids: np.ndarray) -> np.ndarray:
    """RGBA float vertex colours that encode instance ids (red low byte, green high byte)."""
    ids = np.asarray(ids, dtype=np.int64)
    c = np.zeros((len(ids), 4), dtype=np.float32)
    c[:, 0] = (ids & 255) / 255.0
    c[:, 1] = (ids >> 8) / 255.0
    c[:, 3] = 1.0
    return c


def _single_sample_renderer_class(pyrender: Any) -> type:
    from OpenGL import GL

    class _SingleSampleRenderer(pyrender.renderer.Renderer):
        """pyrender's renderer with a single-sampled framebuffer and raw read-back."""

        _main_fb: Any
        _main_fb_dims: tuple[int | None, int | None]

        def _configure_main_framebuffer(self) -> None:
            dims = (self.viewport_width, self.viewport_height)
            if self._main_fb is not None and self._main_fb_dims != dims:
                self._delete_main_framebuffer()
            if self._main_fb is None:
                cb, db = GL.glGenRenderbuffers(2)
                GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, cb)
                GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_RGBA8, *dims)
                GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, db)
                GL.glRenderbufferStorage(GL.GL_RENDERBUFFER, GL.GL_DEPTH_COMPONENT24, *dims)
                fb = GL.glGenFramebuffers(1)
                GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, fb)
                GL.glFramebufferRenderbuffer(GL.GL_DRAW_FRAMEBUFFER, GL.GL_COLOR_ATTACHMENT0, GL.GL_RENDERBUFFER, cb)
                GL.glFramebufferRenderbuffer(GL.GL_DRAW_FRAMEBUFFER, GL.GL_DEPTH_ATTACHMENT, GL.GL_RENDERBUFFER, db)
                self._main_fb = self._main_fb_ms = fb
                self._main_cb = self._main_cb_ms = cb
                self._main_db = self._main_db_ms = db
                self._main_fb_dims = dims

        def _delete_main_framebuffer(self) -> None:
            if self._main_fb is not None:
                GL.glDeleteFramebuffers(1, [self._main_fb])
                GL.glDeleteRenderbuffers(2, [self._main_cb, self._main_db])
            self._main_fb = self._main_cb = self._main_db = None
            self._main_fb_ms = self._main_cb_ms = self._main_db_ms = None
            self._main_fb_dims = (None, None)

        def _sorted_mesh_nodes(self, scene: Any) -> list[Any]:
            # Opaque flat meshes need no sorting, but a fixed order: where two surfaces meet
            # at equal depth the first drawn wins, and pyrender's node set has no stable order.
            return [n for n in scene.depthkit_draw_order if n.mesh.is_visible]

        def _read_main_framebuffer(self, scene: Any, flags: int) -> tuple[bytes, bytes]:
            w, h = self._main_fb_dims
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, self._main_fb)
            depth = GL.glReadPixels(0, 0, w, h, GL.GL_DEPTH_COMPONENT, GL.GL_FLOAT)
            color = GL.glReadPixels(0, 0, w, h, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE)
            return color, depth

    return _SingleSampleRenderer


class Renderer:
    """Depth (m) and instance ids of a world seen through a pinhole camera."""

    def __init__(
        self,
        width: int,
        height: int,
        intrinsics: Intrinsics,
        max_depth_m: float,
        backend: str = "egl",
        znear_m: float = 0.05,
        cull: bool = True,
    ) -> None:
        if width <= 0 or height <= 0 or not max_depth_m > znear_m:
            raise InputError(f"bad render size {width}x{height} or range {max_depth_m} m")
        self._pr = pr = import_pyrender(backend)
        self.width, self.height = int(width), int(height)
        self.intrinsics = intrinsics
        self.max_depth_m = float(max_depth_m)
        self.znear_m = float(znear_m)
        self.cull = cull
        self._osr: Any = None
        try:
            self._osr = pr.OffscreenRenderer(self.width, self.height)
        except Exception as exc:
            raise OpenGLUnavailableError(
                f"cannot create an offscreen OpenGL context with {backend} ({type(exc).__name__}: {exc}); "
                f"install the system packages: {SYSTEM_PACKAGES[backend]}"
            ) from None
        self._osr._renderer.__class__ = _single_sample_renderer_class(pr)
        self._camera = pr.IntrinsicsCamera(
            fx=intrinsics.fx,
            fy=intrinsics.fy,
            cx=intrinsics.cx + 0.5,
            cy=intrinsics.cy + 0.5,
            znear=self.znear_m,
            zfar=self.max_depth_m,
        )
        self._flags = pr.RenderFlags.FLAT
        # farthest point in range: depth max_depth_m along the ray through an image corner
        corner = np.array(
            [
                (max(intrinsics.cx, width - intrinsics.cx) + 1.0) / intrinsics.fx,
                (max(intrinsics.cy, height - intrinsics.cy) + 1.0) / intrinsics.fy,
                1.0,
            ]
        )
        self._cull_radius = self.max_depth_m * float(np.linalg.norm(corner))
        self._world: World | None = None
        self._scene: Any = None
        self._cam_node: Any = None
        self._tiles: list[tuple[Any, np.ndarray, np.ndarray]] = []

    # -- scene -------------------------------------------------------------------------
    def _mesh(self, parts: list[tuple[np.ndarray, np.ndarray, int]]) -> tuple[Any, np.ndarray, np.ndarray]:
        pr = self._pr
        verts, faces, ids = [], [], []
        off = 0
        for v, f, inst in parts:
            verts.append(v)
            faces.append(f + off)
            ids.append(np.full(len(v), inst))
            off += len(v)
        pos = np.concatenate(verts).astype(np.float32)
        prim = pr.Primitive(
            positions=pos,
            indices=np.concatenate(faces).astype(np.uint32),
            color_0=id_colors(np.concatenate(ids)),
            mode=pr.constants.GLTF.TRIANGLES,
            material=pr.MetallicRoughnessMaterial(baseColorFactor=[1.0, 1.0, 1.0, 1.0]),
        )
        return pr.Mesh([prim]), pos.min(0).astype(np.float64), pos.max(0).astype(np.float64)

    def load(self, world: World) -> None:
        """Build the GPU scene of `world` (done once per world; `render` calls it)."""
        if self._world is world:
            return
        pr = self._pr
        lo, hi = np.asarray(world.bounds[0]), np.asarray(world.bounds[1])
        margin = np.array([self.max_depth_m + 2.0, self.max_depth_m + 2.0, self.max_depth_m + 2.0])
        plane_bounds = np.stack([lo - margin, hi + margin])
        tiles: dict[tuple[int, int], list[tuple[np.ndarray, np.ndarray, int]]] = {}
        planes: list[tuple[np.ndarray, np.ndarray, int]] = []
        for obj in world.objects:
            for shape in obj.shapes:
                if shape.kind == "halfspace":
                    v, f = shape.mesh(plane_bounds)
                    planes.append((v, f, obj.instance))
                    continue
                c, _ = shape.bounding_sphere()
                key = (int(np.floor(c[0] / TILE_M)), int(np.floor(c[1] / TILE_M)))
                v, f = shape.mesh()
                tiles.setdefault(key, []).append((v, f, obj.instance))
        scene = pr.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.0, 0.0, 0.0])
        self._tiles = []
        order = []
        for key in sorted(tiles):
            mesh, tlo, thi = self._mesh(tiles[key])
            order.append(scene.add(mesh))
            self._tiles.append((mesh, tlo, thi))
        if planes:
            order.append(scene.add(self._mesh(planes)[0]))
        scene.depthkit_draw_order = order
        self._cam_node = scene.add(self._camera, pose=np.eye(4))
        self._scene = scene
        self._world = world

    # -- rendering ---------------------------------------------------------------------
    def _visible_tiles(self, pose: np.ndarray) -> np.ndarray:
        """Tiles within range and not wholly outside one side of the view frustum (conservative)."""
        if not self.cull or not self._tiles:
            return np.ones(len(self._tiles), dtype=bool)
        lo = np.array([t[1] for t in self._tiles])
        hi = np.array([t[2] for t in self._tiles])
        eye = pose[:3, 3]
        gap = np.maximum(np.maximum(lo - eye, eye - hi), 0.0)
        show = (gap * gap).sum(1) < self._cull_radius**2
        corners = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij"), -1).reshape(8, 3)
        pts = lo[:, None, :] + corners[None] * (hi - lo)[:, None, :]
        cam = (pts - eye) @ pose[:3, :3]  # (tiles, 8, 3) in optical axes
        intr = self.intrinsics
        x, y, z = cam[..., 0], cam[..., 1], cam[..., 2]
        planes = (
            z <= 0.0,
            x * intr.fx < -(intr.cx + 1.0) * z,
            x * intr.fx > (self.width - intr.cx) * z,
            y * intr.fy < -(intr.cy + 1.0) * z,
            y * intr.fy > (self.height - intr.cy) * z,
        )
        for outside in planes:
            show &= ~outside.all(axis=1)
        return show

    def render(self, world: World, camera_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(depth_m float32 (H, W), ids uint16 (H, W)) of `world` from `camera_pose` (camera to world)."""
        self.load(world)
        pose = np.asarray(camera_pose, dtype=np.float64)
        for (mesh, _, _), show in zip(self._tiles, self._visible_tiles(pose), strict=True):
            mesh.is_visible = bool(show)
        self._scene.set_pose(self._cam_node, pose @ GL_FROM_CV)
        color, zbuf = self._osr.render(self._scene, flags=self._flags)
        h, w = self.height, self.width
        z = np.frombuffer(zbuf, dtype=np.float32).reshape(h, w)[::-1]
        rgba = np.frombuffer(color, dtype=np.uint32).reshape(h, w)[::-1]
        n, f = self.znear_m, self.max_depth_m
        # linear depth from the window depth z in [0, 1]: 2nf / (f + n - (2z - 1)(f - n))
        depth = z * np.float32(-2.0 * (f - n))
        depth += np.float32(2.0 * f)
        np.divide(np.float32(2.0 * n * f), depth, out=depth)
        np.copyto(depth, np.float32(f), where=z >= np.float32(1.0))  # nothing in range: max depth
        np.minimum(depth, np.float32(f), out=depth)
        ids = (rgba & np.uint32(0xFFFF)).astype(np.uint16)  # background is cleared to id 0
        return depth, ids

    def close(self) -> None:
        """Free this renderer's OpenGL objects and context.

        pyrender's own ``delete`` also calls ``eglTerminate`` on the display, which EGL shares
        between all contexts of a process, so it would break every other live renderer; this
        destroys only our context.
        """
        osr, self._osr = self._osr, None
        if osr is None:
            return
        platform = osr._platform
        try:
            platform.make_current()
            osr._renderer.delete()
            if hasattr(platform, "_egl_context"):
                from OpenGL import EGL

                EGL.eglMakeCurrent(platform._egl_display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE, EGL.EGL_NO_CONTEXT)
                EGL.eglDestroyContext(platform._egl_display, platform._egl_context)
                platform._egl_context = platform._egl_display = None
            else:
                platform.delete_context()
        finally:
            osr._renderer = osr._platform = None
            self._scene = self._world = None

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # at interpreter shutdown there is nothing left to free
            self.close()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
