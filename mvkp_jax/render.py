"""Offscreen rendering of template views with pyrender: colour, exact depth, keypoints.

One :class:`Renderer` owns one EGL context and one reusable scene; ``render`` moves the
camera (``geometry.camera_pose``, an ``IntrinsicsCamera`` equal to ``geometry.Intrinsics``)
so that ``geometry.project_points`` lands on the rendered pixels. ``render_view`` adds the
authors' crop (alpha box, long side resized, zero padded) and keypoints with depth-buffer
visibility.

pyrender always renders into a 4x multisampled framebuffer; multisampling averages depth
across silhouette edges, so with ``msaa=False`` (the default) the renderer re-allocates
that framebuffer with a single sample and depth is exact per pixel.
"""

from __future__ import annotations

import dataclasses

import numpy as np  # PYOPENGL_PLATFORM is set by the package's __init__, imported first

if not hasattr(np, "infty"):  # pyrender 0.1.45 still uses the alias NumPy 2 removed
    np.infty = np.inf

import pyrender
import trimesh
from numpy.typing import ArrayLike
from OpenGL import GL

from mvkp_jax import geometry, keypoints, preprocess

DEFAULT_DISTANCE = 3.0
DEFAULT_SIZE = 256
Light = tuple[pyrender.light.Light, np.ndarray]  # a light and its 4x4 pose in the object frame


def focal_to_fit(size: int, distance: float = DEFAULT_DISTANCE, radius: float = 0.5,
                 fill: float = 0.9) -> float:
    """Focal length (pixels) at which a sphere of ``radius`` at ``distance`` spans ``fill``
    of a ``size``-pixel frame: a bbox-diagonal-1 object always stays in view, any pose."""
    return fill * (size / 2.0) * np.sqrt(distance**2 - radius**2) / radius


def _bake_texture(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Textured mesh -> a copy with the texture sampled into vertex colours.

    pyrender uploads textures with ``glGenTextures``, whose PyOpenGL 3.1.0 wrapper (the
    version pyrender 0.1.45 pins) fails on Python 3.13's ctypes; vertex colours avoid it.
    """
    if mesh.visual.kind != "texture":
        return mesh
    baked = mesh.copy()
    baked.visual = mesh.visual.to_color()
    return baked


@dataclasses.dataclass
class RenderOutput:
    """One render: color (H, W, 3) uint8, depth (H, W) float32 (0 = background),
    mask (H, W) bool."""

    color: np.ndarray
    depth: np.ndarray
    mask: np.ndarray


def _check_angles(angles: ArrayLike) -> np.ndarray:
    a = np.asarray(angles, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f"angles must be (azimuth, elevation, tilt); got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"angles must be finite degrees; got {a.tolist()}")
    return a


class Renderer:
    """A reusable offscreen renderer (one GL context, one scene, cached meshes).

    Args:
      width, height: image size in pixels.
      focal: focal length in pixels (default: ``focal_to_fit(min(width, height))``).
      msaa: keep pyrender's 4x multisampling (smoother colour, blurred depth at edges).
      smooth: smooth (vertex-normal) shading; faceted shading suits boxy CAD parts.
      znear, zfar: clipping planes.

    Example:
      >>> with Renderer(224, 224) as r:
      ...     out = r.render(mesh, 30.0, 10.0, 0.0)
    """

    def __init__(self, width: int = DEFAULT_SIZE, height: int = DEFAULT_SIZE,
                 focal: float | None = None, *, msaa: bool = False, smooth: bool = False,
                 znear: float = 0.1, zfar: float = 100.0, mesh_cache_size: int = 8):
        if width < 1 or height < 1:
            raise ValueError(f"image size must be positive; got {width}x{height}")
        self.width, self.height = int(width), int(height)
        self.focal = float(focal) if focal is not None else focal_to_fit(min(width, height))
        self.intrinsics = geometry.Intrinsics.centered(self.focal, self.width, self.height)
        self.smooth = smooth
        self._scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 1.0], ambient_light=[0.3] * 3)
        camera = pyrender.IntrinsicsCamera(self.focal, self.focal, self.intrinsics.cx,
                                           self.intrinsics.cy, znear=znear, zfar=zfar)
        self._camera = self._scene.add(camera, pose=np.eye(4))
        self._mesh_node: pyrender.Node | None = None
        # The last few meshes stay in the scene (hidden unless drawn) so that alternating
        # between them (a textured pass and its part-id pass) does not re-upload them.
        self._resident: dict[int, pyrender.Node] = {}
        self._key_light = pyrender.Node(
            light=pyrender.DirectionalLight(color=np.ones(3), intensity=3.0), matrix=np.eye(4))
        self._light_nodes: list[pyrender.Node] = []
        self._cache: dict[int, tuple[object, pyrender.Mesh]] = {}
        self._cache_size = mesh_cache_size
        self._gl = pyrender.OffscreenRenderer(self.width, self.height)
        if not msaa:
            self._single_sample_framebuffer()

    def set_focal(self, focal: float) -> None:
        """Change the focal length (pixels) of later renders and of ``intrinsics``."""
        if not (np.isfinite(focal) and focal > 0):
            raise ValueError(f"focal must be positive and finite; got {focal}")
        self.focal = float(focal)
        self.intrinsics = geometry.Intrinsics.centered(self.focal, self.width, self.height)
        self._camera.camera.fx = self._camera.camera.fy = self.focal

    def _single_sample_framebuffer(self) -> None:
        """Give pyrender's multisample renderbuffers one sample (exact depth)."""
        self._gl._platform.make_current()
        inner = self._gl._renderer
        inner.viewport_width, inner.viewport_height = self.width, self.height
        inner._configure_main_framebuffer()
        for buf, fmt in ((inner._main_cb_ms, GL.GL_RGBA), (inner._main_db_ms,
                                                            GL.GL_DEPTH_COMPONENT24)):
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, buf)
            GL.glRenderbufferStorageMultisample(GL.GL_RENDERBUFFER, 0, fmt, self.width,
                                                self.height)
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, 0)

    def _pyrender_mesh(self, mesh: trimesh.Trimesh | trimesh.Scene | pyrender.Mesh
                       ) -> pyrender.Mesh:
        if isinstance(mesh, pyrender.Mesh):
            return mesh
        hit = self._cache.get(id(mesh))
        if hit is not None and hit[0] is mesh:
            return hit[1]
        if isinstance(mesh, trimesh.Scene):
            parts = list(mesh.dump())
        elif isinstance(mesh, trimesh.Trimesh):
            parts = [mesh]
        else:
            raise TypeError(f"mesh must be a trimesh.Trimesh, trimesh.Scene or pyrender.Mesh; "
                            f"got {type(mesh).__name__}")
        converted = pyrender.Mesh.from_trimesh([_bake_texture(p) for p in parts],
                                               smooth=self.smooth)
        if len(self._cache) >= self._cache_size:
            self._cache.pop(next(iter(self._cache)))
        # Keeping the source object alive keeps its id from being reused by another mesh.
        self._cache[id(mesh)] = (mesh, converted)
        return converted

    def _set_mesh(self, mesh) -> None:
        pm = self._pyrender_mesh(mesh)
        node = self._resident.pop(id(pm), None)
        if node is None or node.mesh is not pm:
            if node is not None:
                self._scene.remove_node(node)
            node = self._scene.add(pm)
        self._resident[id(pm)] = node  # most recent last
        while len(self._resident) > 2:
            self._scene.remove_node(self._resident.pop(next(iter(self._resident))))
        for other in self._resident.values():
            other.mesh.is_visible = other is node
        self._mesh_node = node

    def _set_lights(self, lights: list[Light] | None, camera_pose: np.ndarray) -> None:
        if lights is None and self._light_nodes == [self._key_light]:
            self._scene.set_pose(self._key_light, camera_pose)  # cheaper than re-adding
            return
        for node in self._light_nodes:
            self._scene.remove_node(node)
        if lights is None:  # key light from the camera, plus the scene's ambient term
            self._scene.add_node(self._key_light)
            self._scene.set_pose(self._key_light, camera_pose)
            self._light_nodes = [self._key_light]
        else:
            self._light_nodes = [self._scene.add(light, pose=pose) for light, pose in lights]

    def render(
        self,
        mesh: trimesh.Trimesh | trimesh.Scene | pyrender.Mesh,
        azimuth: float,
        elevation: float,
        tilt: float,
        distance: float = DEFAULT_DISTANCE,
        *,
        lights: list[Light] | None = None,
        bg_color: ArrayLike = (0.0, 0.0, 0.0),
        ambient: float = 0.3,
        flat: bool = False,
    ) -> RenderOutput:
        """Render ``mesh`` (ShapeNet frame) from a viewpoint in degrees.

        Args:
          mesh: the object; the same object is converted for pyrender only once (meshes
        are taken as immutable: pass a new object after editing one in place).
          azimuth, elevation, tilt: the ``geometry`` convention, degrees.
          distance: camera distance from the origin.
          lights: (light, 4x4 pose) pairs replacing the default camera key light.
          bg_color: background RGB in [0, 1].
          ambient: ambient light intensity (grey).
          flat: unlit: every pixel is its vertex colour exactly (``part_id_mesh``).
        Returns:
          RenderOutput with colour, depth (camera z distance, 0 = background), mask.
        """
        angles = _check_angles([azimuth, elevation, tilt])
        if not (np.isfinite(distance) and distance > 0):
            raise ValueError(f"distance must be positive and finite; got {distance}")
        pose = geometry.camera_pose(*angles, distance)
        self._scene.set_pose(self._camera, pose)
        self._set_mesh(mesh)
        self._set_lights(lights, pose)
        self._scene.bg_color = np.append(np.asarray(bg_color, dtype=np.float64), 1.0)
        self._scene.ambient_light = np.full(3, float(ambient))
        flags = pyrender.RenderFlags.FLAT if flat else pyrender.RenderFlags.NONE
        color, depth = self._gl.render(self._scene, flags=flags)
        for node in self._resident.values():  # callers' meshes are left visible
            node.mesh.is_visible = True
        return RenderOutput(np.ascontiguousarray(color[..., :3]), depth, depth > 0)

    def gl_strings(self) -> dict[str, str]:
        """{"vendor", "renderer", "version"} of this context's OpenGL implementation, e.g.
        "llvmpipe (LLVM 15.0.6, 256 bits)" and "4.5 (Core Profile) Mesa 22.3.6": on the CPU
        the pixels are Mesa's (its vector width alone, 128 against 256 bits, changed none of
        the chair renders and images measured on 2026-12-23; another version may)."""
        if self._gl is None:
            raise RuntimeError("the renderer is closed")
        self._gl._platform.make_current()
        names = {"vendor": GL.GL_VENDOR, "renderer": GL.GL_RENDERER, "version": GL.GL_VERSION}
        return {key: GL.glGetString(name).decode(errors="replace")
                for key, name in names.items()}

    def close(self) -> None:
        """Release the GL context (idempotent)."""
        if self._gl is None:
            return
        platform = self._gl._platform
        if type(platform).__name__ == "EGLPlatform":
            # pyrender's delete() also calls eglTerminate on the process-wide EGL display,
            # which kills every other Renderer's context: destroy only this one.
            from OpenGL import EGL

            platform.make_current()
            self._gl._renderer.delete()
            EGL.eglMakeCurrent(platform._egl_display, EGL.EGL_NO_SURFACE, EGL.EGL_NO_SURFACE,
                               EGL.EGL_NO_CONTEXT)
            EGL.eglDestroyContext(platform._egl_display, platform._egl_context)
        else:
            self._gl.delete()
        self._gl = None
        self._cache.clear()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def opengl_info() -> dict[str, str]:
    """``Renderer.gl_strings`` of a fresh 8x8 context: the OpenGL implementation every
    render of this process uses."""
    with Renderer(8, 8) as renderer:
        return renderer.gl_strings()


def material_mesh(parts: list[trimesh.Trimesh], colors: ArrayLike, metallic: ArrayLike,
                  roughness: ArrayLike, smooth: bool = True) -> pyrender.Mesh:
    """One pyrender mesh of ``parts``, part i in RGB ``colors[i]`` (P, 3) with its own gloss
    (``metallic[i]``, ``roughness[i]``: specular highlights differ per material)."""
    colors = np.asarray(colors, float)
    n = len(parts)
    groups: dict[tuple, list[trimesh.Trimesh]] = {}  # one draw call per distinct material
    for part, rgb, m, r in zip(parts, colors, np.broadcast_to(metallic, n),
                               np.broadcast_to(roughness, n)):
        key = (*np.clip(rgb, 0.0, 1.0).tolist(), float(m), float(r))
        groups.setdefault(key, []).append(trimesh.Trimesh(part.vertices, part.faces,
                                                          process=False))
    primitives = []
    for (red, green, blue, m, r), meshes in groups.items():
        material = pyrender.MetallicRoughnessMaterial(
            baseColorFactor=[red, green, blue, 1.0], metallicFactor=m, roughnessFactor=r)
        primitives += pyrender.Mesh.from_trimesh(trimesh.util.concatenate(meshes),
                                                 material=material, smooth=smooth).primitives
    return pyrender.Mesh(primitives=primitives)


def part_id_mesh(parts: list[trimesh.Trimesh]) -> pyrender.Mesh:
    """``parts`` with vertex colour ((i + 1) % 256, (i + 1) // 256, 0) for part i: rendered
    with ``flat=True`` it gives each pixel's part (``decode_part_ids``)."""
    if len(parts) > 65534:
        raise ValueError(f"at most 65534 parts can be told apart; got {len(parts)}")
    codes = []
    for i, part in enumerate(parts):
        code = np.array([(i + 1) % 256, (i + 1) // 256, 0, 255], np.uint8)
        codes.append(np.tile(code, (len(part.vertices), 1)))
    mesh = trimesh.util.concatenate([trimesh.Trimesh(p.vertices, p.faces, process=False)
                                     for p in parts])
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.concatenate(codes))
    return pyrender.Mesh.from_trimesh(mesh, smooth=False)  # one draw call


def decode_part_ids(color: np.ndarray) -> np.ndarray:
    """(H, W) int part index of a ``flat`` render of a ``part_id_mesh`` (-1: background)."""
    c = np.asarray(color, np.int64)
    return c[..., 0] + 256 * c[..., 1] - 1


def backproject(depth: ArrayLike, rows: ArrayLike, cols: ArrayLike, angles: ArrayLike,
                distance: float, intrinsics: geometry.Intrinsics) -> np.ndarray:
    """Object-frame points (P, 3) seen at pixel centres (rows, cols) (P,) with camera
    depth ``depth`` (P,): the inverse of ``geometry.project_points``."""
    z = np.asarray(depth, float)
    u = np.asarray(cols, float) + 0.5
    v = np.asarray(rows, float) + 0.5
    cam = np.stack([(u - intrinsics.cx) * z / intrinsics.focal,
                    -(v - intrinsics.cy) * z / intrinsics.focal, -z], -1)
    pose = geometry.camera_pose(*_check_angles(angles), distance)
    return cam @ pose[:3, :3].T + pose[:3, 3]


@dataclasses.dataclass
class RenderedView:
    """A cropped template view with its keypoints (crop pixels, centres at +0.5).

    Attributes:
      image: (S, S, 3) uint8. mask: (S, S) bool.
      keypoints: (N, 2). keypoint_visible: (N,) bool.
      dense_keypoints: (D, 2). dense_visible: (D,) bool.
      angles: (3,) float32 degrees.
      transform: the crop transform from render to crop pixels.
    """

    image: np.ndarray
    mask: np.ndarray
    keypoints: np.ndarray
    keypoint_visible: np.ndarray
    dense_keypoints: np.ndarray
    dense_visible: np.ndarray
    angles: np.ndarray
    transform: preprocess.CropTransform
    # Dense surface correspondences (``dense_surface``): (S, 2) and (S,); S = 0 unless asked.
    surface_keypoints: np.ndarray = dataclasses.field(
        default_factory=lambda: np.zeros((0, 2), np.float32))
    surface_visible: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, bool))


def render_view(
    renderer: Renderer,
    mesh: trimesh.Trimesh | trimesh.Scene | pyrender.Mesh,
    keypoints3d: ArrayLike,
    schema: keypoints.KeypointSchema | str,
    angles: ArrayLike,
    out_size: int = 224,
    distance: float = DEFAULT_DISTANCE,
    *,
    depth_tol: float = 0.01,
    surface3d: ArrayLike | None = None,
    **render_kwargs,
) -> RenderedView:
    """Render, crop to the object's alpha box and project sparse and dense keypoints.

    Args:
      renderer: the shared renderer.
      mesh: object in the ShapeNet frame.
      keypoints3d: (N, 3) sparse keypoints of ``mesh``, schema order.
      schema: the class schema or its name.
      angles: (3,) azimuth, elevation, tilt in degrees.
      out_size: side of the square crop.
      distance: camera distance.
      depth_tol: depth-buffer visibility tolerance (``keypoints.visible_by_depth``).
      surface3d: optional (S, 3) surface points, NaN where absent (``dense_surface``),
        projected into ``surface_keypoints`` / ``surface_visible``.
      **render_kwargs: passed to ``Renderer.render`` (lights, bg_color, ambient).
    Raises:
      ValueError: for NaN angles, an unknown category, wrong keypoint shape, or an empty render.
    """
    if isinstance(schema, str):
        schema = keypoints.get_schema(schema)
    a = _check_angles(angles)
    pts = np.asarray(keypoints3d, dtype=np.float64)
    if pts.shape != (schema.num_keypoints, 3):
        raise ValueError(f"keypoints3d must be ({schema.num_keypoints}, 3) for "
                         f"{schema.category}; got {pts.shape}")
    out = renderer.render(mesh, *a, distance, **render_kwargs)
    if not out.mask.any():
        raise ValueError(f"the object is not in view at angles {a.tolist()}, "
                         f"distance {distance}")
    dense3d, _ = keypoints.densify(schema, pts)
    surface = np.zeros((0, 3)) if surface3d is None else np.asarray(surface3d, np.float64)
    surface_exists = np.isfinite(surface).all(-1)
    both = np.concatenate([pts, dense3d, np.where(surface_exists[:, None], surface, 0.0)])
    pix, depth = geometry.project_points(both, *a, distance, renderer.intrinsics)
    visible = keypoints.visible_by_depth(depth, pix, out.depth, tol=depth_tol)
    visible[len(visible) - len(surface):] &= surface_exists
    box = preprocess.box_from_mask(out.mask)
    image, pix_crop, transform = preprocess.crop_and_resize(out.color, box, out_size, pix)
    mask, _, _ = preprocess.crop_and_resize(out.mask, box, out_size)
    n, nd = schema.num_keypoints, schema.num_keypoints + schema.num_dense
    return RenderedView(
        image=image, mask=mask,
        keypoints=pix_crop[:n].astype(np.float32), keypoint_visible=visible[:n],
        dense_keypoints=pix_crop[n:nd].astype(np.float32), dense_visible=visible[n:nd],
        angles=a.astype(np.float32), transform=transform,
        surface_keypoints=pix_crop[nd:].astype(np.float32), surface_visible=visible[nd:],
    )


def sample_random_views(rng: np.random.Generator, n: int) -> np.ndarray:
    """The authors' random template views: (n, 3) azimuth U[0, 360), elevation N(10, 10),
    tilt N(0, 5), degrees."""
    return np.stack([rng.uniform(0.0, 360.0, n), rng.normal(10.0, 10.0, n),
                     rng.normal(0.0, 5.0, n)], axis=-1)
