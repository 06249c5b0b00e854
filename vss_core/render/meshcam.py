"""The capture camera for meshes: a triangle mesh rendered into a depth map and a texture.

:class:`~vss_core.render.renderer.FaceRenderer` draws a session's frame (a depth map and
its texture) as a picture through a perspective camera; it cannot go the other way.
:class:`MeshCamera` does: it rasterises a triangle mesh, in the capture camera's
coordinates (mm, ``x`` right, ``y`` down, ``z`` away from the camera), along the optical
axis (orthographic, as the session format's depth maps are, see
:data:`vss_core.capture.session.DEFAULT_PIXEL_MM`) over ``field_mm`` (rows, cols)
centred on the axis, and returns at every depth pixel centre the depth of the nearest
surface (mm, NaN where none) and at every texture pixel centre its albedo (linear RGB):

* sampled from a texture image at the mesh's UV coordinates (bilinear; OBJ's convention,
  ``v`` up from the image's bottom row),
* or interpolated from per-vertex colours,
* or, for an untextured mesh, a shaded grey: ``0.75 * (0.25 + 0.75 * abs(n . l))``
  with the per-vertex normal ``n`` and a light from the camera (``l`` = towards it).

Both passes use the same OpenGL context as the renderer (Mesa's EGL, llvmpipe on a
machine without a GPU); the depth test keeps the nearest surface.  A camera is not
thread-safe: give every thread its own.
"""

from __future__ import annotations

import numpy as np

from ..errors import RenderError, RenderInputError
from .renderer import _MESA_HINT

__all__ = ["MeshCamera", "vertex_normals", "srgb_to_linear"]

_F32 = np.float32
_NEAR, _FAR = 0.0, 100000.0  # mm along the optical axis kept by the depth buffer

_VERTEX = """
#version 330
in vec3 in_pos;
in vec2 in_uv;
in vec3 in_col;
in vec3 in_nrm;
uniform vec2 half_field;  // (x, y) half extents, mm
out float v_z;
out vec2 v_uv;
out vec3 v_col;
out vec3 v_nrm;
void main() {
    gl_Position = vec4(in_pos.x / half_field.x, in_pos.y / half_field.y,
                       2.0 * (in_pos.z - NEAR) / (FAR - NEAR) - 1.0, 1.0);
    v_z = in_pos.z;
    v_uv = vec2(in_uv.x, 1.0 - in_uv.y);  // OBJ v is up from the image's last row
    v_col = in_col;
    v_nrm = in_nrm;
}
""".replace("NEAR", f"{_NEAR:.1f}").replace("FAR", f"{_FAR:.1f}")

_FRAGMENT = """
#version 330
uniform sampler2D image;  // linear RGB, row 0 = the image's top row
uniform int mode;         // 0: image at uv, 1: vertex colour, 2: shaded grey
uniform int depth_pass;
in float v_z;
in vec2 v_uv;
in vec3 v_col;
in vec3 v_nrm;
out vec4 f_out;
void main() {
    if (depth_pass == 1) { f_out = vec4(v_z, 0.0, 0.0, 1.0); return; }
    vec3 c;
    if (mode == 0) c = texture(image, v_uv).rgb;
    else if (mode == 1) c = v_col;
    else {
        vec3 n = normalize(v_nrm);
        c = vec3(0.75 * (0.25 + 0.75 * abs(n.z)));  // light from the camera, either winding
    }
    f_out = vec4(c, 1.0);
}
"""

_SRGB_LUT = None


def srgb_to_linear(img: np.ndarray) -> np.ndarray:
    """sRGB-encoded image to linear RGB.

    Parameters
    ----------
    img : (h, w, 3) uint8 or uint16, or float in 0..1

    Returns
    -------
    (h, w, 3) float32
    """
    global _SRGB_LUT
    if img.dtype == np.uint8:
        if _SRGB_LUT is None:
            _SRGB_LUT = srgb_to_linear(np.arange(256, dtype=np.float64) / 255.0)
        return _SRGB_LUT[img]
    c = img.astype(np.float64) / 65535.0 if img.dtype == np.uint16 else img.astype(np.float64)
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(_F32)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit vertex normals, the area-weighted mean of the adjacent faces' normals.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int

    Returns
    -------
    (V, 3) float32
        Oriented by the faces' winding (counter-clockwise seen from the outside);
        zero for a vertex on no face.
    """
    v = np.asarray(vertices, dtype=np.float64)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    fn = np.cross(b - a, c - a)
    n = np.zeros_like(v)
    for k in range(3):
        for j in range(3):
            n[:, j] += np.bincount(faces[:, k], weights=fn[:, j], minlength=len(v))
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return (n / np.where(norm > 0, norm, 1.0)).astype(_F32)


class MeshCamera:
    """Renders triangle meshes into depth maps and textures of one size each.

    Parameters
    ----------
    depth_shape : (int, int)
        Rows and columns of the depth map.
    texture_shape : (int, int)
        Rows and columns of the texture.
    field_mm : (float, float)
        Field of view (rows, cols) in mm of both, centred on the optical axis.

    Raises
    ------
    RenderError
        When no OpenGL 3.3 context can be made through EGL.
    """

    def __init__(self, depth_shape, texture_shape, field_mm=(200.0, 200.0)):
        self.depth_shape = tuple(int(v) for v in depth_shape)
        self.texture_shape = tuple(int(v) for v in texture_shape)[:2]
        self.field_mm = (float(field_mm[0]), float(field_mm[1]))
        if len(self.depth_shape) != 2 or min(self.depth_shape + self.texture_shape) < 1 \
                or min(self.field_mm) <= 0:
            raise RenderInputError(f"MeshCamera: depth_shape {depth_shape!r}, texture_shape "
                                   f"{texture_shape!r}, field_mm {field_mm!r}; expected "
                                   "positive (rows, cols) pairs")
        try:
            import moderngl
            self._ctx = moderngl.create_standalone_context(backend="egl", require=330)
        except Exception as err:
            raise RenderError(f"MeshCamera: cannot create an OpenGL context ({err}); "
                              f"{_MESA_HINT}") from err
        self._mgl = moderngl
        ctx = self._ctx
        self._prog = ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT)
        self._prog["half_field"].value = (self.field_mm[1] / 2, self.field_mm[0] / 2)
        if "image" in self._prog:
            self._prog["image"].value = 0
        H, W = self.depth_shape
        TH, TW = self.texture_shape
        self._fbo_depth = ctx.framebuffer(color_attachments=[ctx.renderbuffer((W, H), 1, dtype="f4")],
                                          depth_attachment=ctx.depth_renderbuffer((W, H)))
        self._fbo_tex = ctx.framebuffer(color_attachments=[ctx.renderbuffer((TW, TH), 4, dtype="f4")],
                                        depth_attachment=ctx.depth_renderbuffer((TW, TH)))
        self._image = None
        self._bufs = {}
        self._vao = None
        self._n_index = 0
        self._mode = 2

    # -- inputs -------------------------------------------------------------------
    def _buffer(self, name: str, data: np.ndarray):
        data = np.ascontiguousarray(data)
        buf = self._bufs.get(name)
        if buf is None or buf.size != data.nbytes:
            if buf is not None:
                buf.release()
            buf = self._bufs[name] = self._ctx.buffer(data.tobytes(), dynamic=True)
            self._vao = None
        else:
            buf.write(data.tobytes())
        return buf

    def set_mesh(self, faces: np.ndarray, n_vertices: int, *, uv: np.ndarray | None = None,
                 colors: np.ndarray | None = None, image: np.ndarray | None = None) -> None:
        """Set the topology and what colours it (kept until the next call).

        Parameters
        ----------
        faces : (F, 3) int
            Vertex indices, all ``< n_vertices``.
        n_vertices : int
        uv : (n_vertices, 2) float, optional
            With ``image``: texture coordinates (OBJ convention).
        colors : (n_vertices, 3) float, optional
            Linear RGB per vertex (used when there is no image).
        image : (h, w, 3) float, optional
            Linear RGB texture image, row 0 at the top.
        """
        with self._ctx:
            self._set_mesh(faces, n_vertices, uv, colors, image)

    def _set_mesh(self, faces, n_vertices, uv, colors, image) -> None:
        faces = np.ascontiguousarray(faces, dtype=np.uint32)
        self._buffer("index", faces)
        self._n_index = int(faces.size)
        n = int(n_vertices)
        if image is not None and uv is not None:
            self._mode = 0
            self._buffer("uv", np.asarray(uv, _F32).reshape(n, 2))
            self._set_image(image)
        elif colors is not None:
            self._mode = 1
            self._buffer("col", np.asarray(colors, _F32).reshape(n, 3))
        else:
            self._mode = 2
        for name, width in (("uv", 2), ("col", 3), ("nrm", 3)):
            if name not in self._bufs or self._bufs[name].size != n * width * 4:
                self._buffer(name, np.zeros((n, width), _F32))
        if "pos" not in self._bufs or self._bufs["pos"].size != n * 12:
            self._buffer("pos", np.zeros((n, 3), _F32))

    def set_image(self, image: np.ndarray) -> None:
        """Replace the texture image (same topology and UVs): ``(h, w, 3)`` linear float."""
        with self._ctx:
            self._set_image(image)

    def _set_image(self, image: np.ndarray) -> None:
        img = np.ascontiguousarray(image, dtype=np.float16)
        h, w = img.shape[:2]
        if self._image is None or self._image.size != (w, h):
            if self._image is not None:
                self._image.release()
            self._image = self._ctx.texture((w, h), 3, dtype="f2")
            self._image.filter = (self._mgl.LINEAR, self._mgl.LINEAR)
            self._image.repeat_x = self._image.repeat_y = False
        self._image.write(img.tobytes())

    # -- drawing ------------------------------------------------------------------
    def render(self, vertices: np.ndarray, faces: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Depth and texture of the mesh with these vertex positions.

        Parameters
        ----------
        vertices : (V, 3) float
            Capture camera coordinates, mm (``z`` > 0 in front of the camera).
        faces : (F, 3) int, optional
            The topology of :meth:`set_mesh` (needed only for the shaded mode's normals).

        Returns
        -------
        depth : (H, W) float32
            mm, NaN where no triangle covers the pixel centre.
        texture : (TH, TW, 3) float32
            Linear RGB; 0 where no triangle covers the pixel centre.
        """
        if self._ctx is None:
            raise RenderError("MeshCamera.render: the camera is closed")
        v = np.ascontiguousarray(vertices, dtype=_F32)
        if self._mode == 2 and faces is None:
            raise RenderInputError("MeshCamera.render: a shaded (untextured) mesh needs "
                                   "its faces for the normals")
        normals = vertex_normals(v, np.asarray(faces)) if self._mode == 2 else None
        with self._ctx:
            return self._render(v, normals)

    def _render(self, v: np.ndarray, normals) -> tuple[np.ndarray, np.ndarray]:
        self._buffer("pos", v)
        if normals is not None:
            self._buffer("nrm", normals)
        if self._vao is None:
            b = self._bufs
            self._vao = self._ctx.vertex_array(
                self._prog, [(b["pos"], "3f", "in_pos"), (b["uv"], "2f", "in_uv"),
                             (b["col"], "3f", "in_col"), (b["nrm"], "3f", "in_nrm")],
                index_buffer=b["index"], index_element_size=4)
        mgl = self._mgl
        H, W = self.depth_shape
        TH, TW = self.texture_shape
        self._ctx.enable(mgl.DEPTH_TEST)
        self._ctx.disable(mgl.CULL_FACE | mgl.BLEND)
        self._prog["mode"].value = self._mode
        if self._mode == 0:
            self._image.use(0)
        for fbo, depth_pass in ((self._fbo_depth, 1), (self._fbo_tex, 0)):
            fbo.use()
            fbo.clear(-1.0 if depth_pass else 0.0, 0.0, 0.0, 0.0, depth=1.0)
            self._prog["depth_pass"].value = depth_pass
            if self._n_index:
                self._vao.render(mgl.TRIANGLES, vertices=self._n_index)
        depth = np.frombuffer(self._fbo_depth.read(components=1, dtype="f4"),
                              _F32).reshape(H, W).copy()
        tex = np.frombuffer(self._fbo_tex.read(components=3, dtype="f4"),
                            _F32).reshape(TH, TW, 3).copy()
        depth[depth < 0] = np.nan
        return depth, tex

    # -- life ---------------------------------------------------------------------
    def close(self) -> None:
        """Release the OpenGL context (idempotent)."""
        ctx, self._ctx = self._ctx, None
        if ctx is not None:
            ctx.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
