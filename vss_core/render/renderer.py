"""Offscreen OpenGL rendering of a textured depth map into video frames.

:class:`FaceRenderer` turns one frame of the corpus (a depth map in mm from the
capture camera and a linear-RGB texture over the same field of view) into an sRGB
``uint8`` picture, seen by a perspective camera at the capture camera, with the head
rotated by a small yaw/pitch/roll about a centre behind the face and lit by one
directional light (Lambert plus ambient, times the texture's albedo).

Geometry: a static grid mesh with a vertex every ``RenderParams.mesh_step`` depth
pixels (pixel centres, ``x`` right and ``y`` down in mm over ``field_mm`` (rows, cols)
centred on the optical axis), two triangles per quad.  Per frame the renderer uploads
the vertices' depths, an index buffer of the quads to draw, and a *surface texture*
at depth resolution holding the unit normal (from central differences in mm of the
NaN-aware smoothed depth) and the validity (1 where the depth is finite).  The
fragment shader takes normals and validity from that texture, so shading and outline
are per depth pixel whatever the mesh step; fragments whose bilinear validity is below
one half are discarded (and the half-way contour is anti-aliased against the
background).  The mesh only places the surface in space: on Mesa's llvmpipe the cost
is per triangle (~0.2 us each on a 2-core machine), so a vertex per depth pixel (80k
triangles) cannot render in 20 ms, a vertex per 2 (20k, about half of them culled on a
face) can.

NaN never reaches the GPU: invalid depth pixels get the mean of their valid
neighbours (or nothing, far from the surface), and only quads whose four corners have
valid depth nearby are drawn.

Image orientation: row 0 of the returned frame is the top of the face (row 0 of the
depth map) and column 0 its left (column 0), i.e. the view of the capture camera.
(Clip-space ``y`` is the camera's ``y`` unflipped; OpenGL's bottom-up framebuffer rows
then read out top-down.)

The OpenGL context is Mesa's EGL (llvmpipe on a machine without a GPU), created once
per renderer with its offscreen framebuffer.  A renderer is not thread-safe: give
every worker its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from numbers import Real

import numpy as np

from ..errors import RenderError, RenderInputError
from ..geometry import rotation_matrix
from ..params import RenderParams

__all__ = ["FaceRenderer", "PreparedSurface", "RenderError", "RenderInputError", "SRGB_GLSL",
           "mesh_grid", "surface_arrays", "surface_normals"]

_MESA_HINT = ("an OpenGL 3.3 context through EGL is needed; on Debian/Ubuntu Mesa's EGL "
              "comes with: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1")
_NEAR_MM, _FAR_MM = 10.0, 20000.0
_F32 = np.float32


_VERTEX = """
#version 330
in vec2 in_xy;
in float in_z;
uniform mat3 rot;
uniform vec3 pivot;
uniform vec3 shift;    // head translation, mm
uniform vec2 field;    // (x extent, y extent) mm
uniform vec2 focal;    // clip x, y per unit x/z, y/z
uniform vec2 depth_ab; // clip z = a * z + b, w = z
uniform float offset;  // camera behind the capture camera, mm
out vec2 v_uv;
void main() {
    vec3 p = rot * (vec3(in_xy, in_z) - pivot) + pivot + shift;
    float z = p.z + offset;
    gl_Position = vec4(p.x * focal.x, p.y * focal.y, depth_ab.x * z + depth_ab.y, z);
    v_uv = in_xy / field + 0.5;
}
"""

SRGB_GLSL = """
vec3 to_srgb(vec3 c) {
    // 1.055 c^(1/2.4) - 0.055 within 0.25/255 by three square roots (pow is slow on
    // software rasterisers); linear below 0.0031308
    c = clamp(c, 0.0, 1.0);
    vec3 s1 = sqrt(c);
    vec3 s2 = sqrt(s1);
    vec3 s3 = sqrt(s2);
    vec3 hi = 0.662002687 * s1 + 0.684122060 * s2 - 0.323583601 * s3 - 0.0225411470 * c;
    return mix(12.92 * c, hi, step(0.0031308, c));
}
"""
"""The sRGB encoding of the fragment shader (GLSL 3.30 and GLSL ES 3.00 alike; the web
viewer's page uses the same)."""

_FRAGMENT = """
#version 330
uniform sampler2D albedo;  // linear RGB
uniform sampler2D surface; // xyz: unit normal (camera coordinates), w: validity
uniform mat3 rot;
uniform vec3 light;        // towards the light, camera coordinates (z away from camera)
uniform float ambient;
uniform float diffuse;
in vec2 v_uv;
out vec4 f_color;
{srgb}void main() {
    vec4 s = texture(surface, v_uv);
    float cover = clamp((s.w - 0.5) / max(fwidth(s.w), 1e-3) + 0.5, 0.0, 1.0);
    if (s.w < 0.5 || cover <= 0.0) discard;
    vec3 a = texture(albedo, v_uv).rgb;
    if (any(isnan(a))) a = vec3(0.0);
    float lam = max(dot(normalize(rot * s.xyz), light), 0.0);
    f_color = vec4(to_srgb(a * (ambient + diffuse * lam)), cover);
}
""".replace("{srgb}", SRGB_GLSL)


def _gradient(z: np.ndarray, valid: np.ndarray, support: np.ndarray, axis: int,
              step: float) -> np.ndarray:
    """Derivative of ``z`` along ``axis`` (0 where there is no neighbour to use).

    A valid pixel uses its valid neighbours only; an invalid pixel of the support
    (where ``z`` holds extended depth) uses its neighbours in the support.  The mean of
    the forward and backward differences is the central difference.
    """
    lo = (slice(None),) * axis + (slice(None, -1),)
    hi = (slice(None),) * axis + (slice(1, None),)
    v0, v1, s0, s1 = valid[lo], valid[hi], support[lo], support[hi]
    fwd = s0 & (v1 | (s1 & ~v0))  # pixel i uses the difference to i + 1
    bwd = s1 & (v0 | (s0 & ~v1))  # pixel i + 1 uses the difference to i
    d = np.diff(z, axis=axis) * _F32(1.0 / step)
    total = np.zeros(z.shape, _F32)
    count = np.zeros(z.shape, _F32)
    total[lo] += np.where(fwd, d, _F32(0.0))
    total[hi] += np.where(bwd, d, _F32(0.0))
    count[lo] += fwd
    count[hi] += bwd
    return total / np.maximum(count, _F32(1.0))


def _correlate(x: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``x`` (H, W) filtered by the separable kernel ``weights`` (odd length) along both
    axes, edges mirrored (``d c b a | a b c d``, scipy.ndimage's ``"reflect"``); sums in
    float64, each pass rounded to float32 as scipy.ndimage does (no scipy import: a
    synthesis that only draws does not pay for it)."""
    r = len(weights) // 2
    out = np.asarray(x, dtype=_F32)
    for axis in (0, 1):
        n = out.shape[axis]
        pad = [(0, 0), (0, 0)]
        pad[axis] = (r, r)
        xp = np.pad(out, pad, mode="symmetric").astype(np.float64)
        acc = np.zeros(out.shape, np.float64)
        for k, w in enumerate(weights):
            acc += float(w) * (xp[k:k + n] if axis == 0 else xp[:, k:k + n])
        out = acc.astype(_F32)
    return out


def _gaussian_weights(sigma: float, truncate: float) -> np.ndarray:
    r = int(truncate * sigma + 0.5)
    x = np.arange(-r, r + 1, dtype=np.float64)
    w = np.exp(-0.5 * (x / sigma) ** 2)
    return w / w.sum()


def _box_weights(size: int) -> np.ndarray:
    return np.full(size, 1.0 / size)


def _smoothed(zf: np.ndarray, vf: np.ndarray, valid: np.ndarray, sigma: float):
    """NaN-aware smoothing: depth over the support, the support mask.

    ``zf`` is the depth with 0 at invalid pixels, ``vf`` the validity as float32.
    With ``sigma == 0`` valid pixels keep their depth and invalid ones next to a valid
    one get the mean of their valid 3x3 neighbours.
    """
    w = _gaussian_weights(sigma, 2.0) if sigma > 0 else _box_weights(3)
    num, den = _correlate(zf, w), _correlate(vf, w)
    support = den > _F32(1e-3)
    zs = num / np.where(support, den, _F32(1.0))
    if sigma <= 0:
        zs = np.where(valid, zf, zs)
    return zs, support


def _normals_into(n: np.ndarray, zs: np.ndarray, valid: np.ndarray, support: np.ndarray,
                  spacing) -> None:
    """Kernel of :func:`surface_normals`: ``zs`` finite over ``support`` (>= ``valid``)."""
    gx = _gradient(zs, valid, support, 1, float(spacing[1]))
    gy = _gradient(zs, valid, support, 0, float(spacing[0]))
    inv = gx * gx
    inv += gy * gy
    inv += _F32(1.0)
    np.sqrt(inv, out=inv)
    np.divide(_F32(1.0), inv, out=inv)
    np.multiply(gx, inv, out=n[..., 0])
    np.multiply(gy, inv, out=n[..., 1])
    np.negative(inv, out=n[..., 2])


def surface_normals(depth: np.ndarray, spacing, smooth_px: float = 0.0) -> np.ndarray:
    """Outward unit normals of a depth map, in camera coordinates.

    Parameters
    ----------
    depth : (H, W) float
        mm from the camera, NaN where there is no surface.
    spacing : (float, float)
        mm between rows and between columns.
    smooth_px : float
        Gaussian sigma (pixels) of a NaN-aware smoothing of the depth first (0: none).

    Returns
    -------
    (H, W, 3) float32
        ``(dz/dx, dz/dy, -1)`` normalised (x right, y down, z away from the camera:
        the normal points at the camera).  Central differences where both
        neighbours have a surface, one-sided where one has, flat ``(0, 0, -1)``
        where none has.  Invalid pixels next to the surface get the normal of the
        depth extended into them; the result is always finite.
    """
    z = np.asarray(depth, dtype=_F32)
    if z.ndim != 2:
        raise RenderInputError(f"surface_normals: depth has shape {z.shape}; expected (H, W)")
    valid = np.isfinite(z)
    zs, support = _smoothed(np.where(valid, z, _F32(0.0)), valid.astype(_F32), valid,
                            float(smooth_px))
    n = np.empty(z.shape + (3,), _F32)
    _normals_into(n, zs, valid, support, spacing)
    return n


def mesh_grid(shape, step: int) -> tuple[np.ndarray, np.ndarray]:
    """Depth rows and columns that carry a mesh vertex: every ``step``-th, and the last.

    Parameters
    ----------
    shape : (int, int)
        Depth map rows and columns ``(H, W)``.
    step : int
        Depth pixels between vertices (``RenderParams.mesh_step``).

    Returns
    -------
    rows : (h,) int64
    cols : (w,) int64
    """
    H, W = shape
    return (np.unique(np.r_[np.arange(0, H, step), H - 1]),
            np.unique(np.r_[np.arange(0, W, step), W - 1]))


def surface_arrays(depth: np.ndarray, spacing, smooth_px: float, step: int):
    """What a frame's surface is drawn from: per-pixel normal and validity, vertex depths.

    The kernel of :meth:`FaceRenderer.render` (and of the web viewer, which draws the
    same surface with WebGL).  A vertex has depth when a valid pixel lies within
    ``step + 1`` pixels (per axis): then every fragment with bilinear validity > 0
    lies in a quad whose four corners have depth.

    Parameters
    ----------
    depth : (H, W) float32
        mm from the capture camera, NaN where there is no surface.
    spacing : (float, float)
        mm between rows and between columns.
    smooth_px : float
        Gaussian sigma (pixels) of the NaN-aware smoothing before the normals are taken.
    step : int
        Depth pixels between mesh vertices (see :func:`mesh_grid`).

    Returns
    -------
    surface : (H, W, 4) float32
        Unit normal in camera coordinates (x right, y down, z away from the camera;
        see :func:`surface_normals`) and the validity (1 where ``depth`` is finite).
    vertex_depth : (h, w) float32
        Depth of the vertices of :func:`mesh_grid`: the smoothed depth over its
        support, else the mean valid depth in a ``2 (step + 1) + 1`` window; NaN where
        the vertex has no depth (no valid pixel near it).
    """
    z = np.asarray(depth, dtype=_F32)
    valid = np.isfinite(z)
    vf = valid.astype(_F32)
    zf = np.where(valid, z, _F32(0.0))
    zs, support = _smoothed(zf, vf, valid, float(smooth_px))
    surface = np.empty(z.shape + (4,), _F32)
    _normals_into(surface[..., :3], zs, valid, support, spacing)
    surface[..., 3] = vf
    rows, cols = np.ix_(*mesh_grid(z.shape, step))
    window = 2 * (step + 1) + 1
    num = _correlate(zf, _box_weights(window))[rows, cols]
    den = _correlate(vf, _box_weights(window))[rows, cols]
    has = den > _F32(0.5 / window**2)
    vz = np.where(support[rows, cols], zs[rows, cols], num / np.where(has, den, _F32(1.0)))
    return surface, np.where(has, vz, _F32(np.nan)).astype(_F32)


def _shape2(name, v, min_size=2):
    try:
        out = tuple(int(x) for x in v)
    except (TypeError, ValueError):
        out = ()
    if len(out) != 2 or min(out) < min_size or any(int(x) != x for x in v):
        raise RenderInputError(f"FaceRenderer: {name} is {v!r}; expected (rows, cols) with "
                               f"both >= {min_size}")
    return out


def _compose(surface_map, rot: np.ndarray, shift: np.ndarray, pivot: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """The (rotation, shift) about the renderer's pivot point ``P`` that does
    ``surface_map`` and then the head motion ``R (Q - P) + P + s``: ``R A`` and
    ``R (A (P - c) + c + b - P) + s``."""
    try:
        a, b, c = (np.asarray(v, dtype=np.float64) for v in surface_map)
    except (TypeError, ValueError):
        a = b = c = np.empty(0)
    if a.shape != (3, 3) or b.shape != (3,) or c.shape != (3,) or not (
            np.isfinite(a).all() and np.isfinite(b).all() and np.isfinite(c).all()):
        raise RenderInputError(f"FaceRenderer.render: surface_map is {surface_map!r}; "
                               "expected (A (3, 3), b (3,), c (3,)), all finite")
    return rot @ a, rot @ (a @ (pivot - c) + c + b - pivot) + shift


@dataclass(frozen=True)
class PreparedSurface:
    """One depth map made ready to draw (:meth:`FaceRenderer.prepare`).

    Attributes
    ----------
    surface : (H, W, 4) float32
        Normals and validity (:func:`surface_arrays`).
    vertex_depth : (h, w) float32
        Vertex depths, NaN where a vertex has none.
    quads : (6 k,) uint32
        Vertex indices of the two triangles of every quad whose corners have depth.
    """

    surface: np.ndarray
    vertex_depth: np.ndarray
    quads: np.ndarray


class FaceRenderer:
    """Renders textured depth maps of one size into frames of one size.

    Parameters
    ----------
    depth_shape : (int, int)
        Rows and columns ``(H, W)`` of every depth map.
    texture_shape : (int, int) or (int, int, 3)
        Rows and columns ``(TH, TW)`` of every texture.
    params : RenderParams, optional
        Frame size, field of view, lighting, camera (default ``RenderParams()``).

    Raises
    ------
    RenderError
        When no OpenGL 3.3 context can be created through EGL (the message names the
        Debian packages that provide Mesa's EGL), or the framebuffer asks for more
        multisamples than the driver offers.
    RenderInputError
        For malformed shapes.

    Examples
    --------
    >>> with FaceRenderer((200, 200), (512, 512)) as r:  # doctest: +SKIP
    ...     rgb = r.render(depth, texture, (1.0, -0.5, 0.0))
    """

    def __init__(self, depth_shape, texture_shape, params: RenderParams | None = None):
        params = RenderParams() if params is None else params
        if not isinstance(params, RenderParams):
            raise TypeError(f"FaceRenderer: params must be RenderParams, got "
                            f"{type(params).__name__}")
        self.params = params
        self.depth_shape = _shape2("depth_shape", depth_shape)
        tshape = tuple(texture_shape)
        if len(tshape) == 3 and tshape[2] == 3:
            tshape = tshape[:2]
        self.texture_shape = _shape2("texture_shape", tshape, 1)
        self._ctx = None
        try:
            import moderngl
        except ImportError as err:  # pragma: no cover - a declared dependency
            raise RenderError(f"FaceRenderer: moderngl is not installed ({err})") from err
        try:
            self._ctx = moderngl.create_standalone_context(backend="egl", require=330)
        except Exception as err:
            raise RenderError(f"FaceRenderer: cannot create an OpenGL context ({err}); "
                              f"{_MESA_HINT}") from err
        try:
            self._setup(moderngl)
        except RenderError:
            self.close()
            raise
        except Exception as err:
            self.close()
            raise RenderError(f"FaceRenderer: cannot set up OpenGL resources ({err})") from err

    # -- set-up ---------------------------------------------------------------------
    def _setup(self, moderngl):
        ctx, p = self._ctx, self.params
        H, W = self.depth_shape
        size = (p.width, p.height)
        if p.msaa > ctx.max_samples:
            raise RenderError(f"FaceRenderer: RenderParams.msaa is {p.msaa}, but the OpenGL "
                              f"driver ({ctx.info.get('GL_RENDERER', '?')}) offers at most "
                              f"{ctx.max_samples} samples")
        self._prog = ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT)
        fy_mm, fx_mm = p.field_mm
        self._spacing = (fy_mm / H, fx_mm / W)
        # mesh vertices: every mesh_step-th pixel centre, and the last row / column
        step = p.mesh_step
        self._rows, self._cols = mesh_grid((H, W), step)
        h, w = self._rows.size, self._cols.size
        xy = np.empty((h, w, 2), _F32)
        xy[..., 0] = ((self._cols + 0.5) * self._spacing[1] - fx_mm / 2)[None, :]
        xy[..., 1] = ((self._rows + 0.5) * self._spacing[0] - fy_mm / 2)[:, None]
        a = (np.arange(h - 1)[:, None] * w + np.arange(w - 1)[None, :]).ravel()
        self._quads = np.stack([a, a + w, a + 1, a + 1, a + w, a + w + 1],
                               axis=1).astype(np.uint32)
        self._static = ctx.buffer(xy.tobytes())
        self._zbuf = ctx.buffer(reserve=h * w * 4, dynamic=True)
        self._index = ctx.buffer(reserve=self._quads.nbytes, dynamic=True)
        self._vao = ctx.vertex_array(
            self._prog, [(self._static, "2f", "in_xy"), (self._zbuf, "1f", "in_z")],
            index_buffer=self._index, index_element_size=4)
        # per-pixel surface (normal, validity) and albedo textures
        self._surface = ctx.texture((W, H), 4, dtype="f4")
        self._surface.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self._surface.repeat_x = self._surface.repeat_y = False
        self._textures = {}  # made on first use, one per upload dtype
        # framebuffers: the drawing target (multisampled if asked), read from a plain
        # one; the shader writes sRGB-encoded colour (an sRGB framebuffer, encoding and
        # blending in the driver, measured slower on llvmpipe)
        self._fbo = ctx.framebuffer(color_attachments=[ctx.renderbuffer(size, 4)],
                                    depth_attachment=ctx.depth_renderbuffer(size))
        self._fbo_ms = None
        if p.msaa:
            self._fbo_ms = ctx.framebuffer(
                color_attachments=[ctx.renderbuffer(size, 4, samples=p.msaa)],
                depth_attachment=ctx.depth_renderbuffer(size, samples=p.msaa))
        # uniforms fixed for the renderer's life
        f = 1.0 / math.tan(math.radians(p.fov_deg) / 2.0)
        self._prog["focal"].value = (f * p.height / p.width, f)
        far = _FAR_MM + p.camera_offset_mm
        self._prog["depth_ab"].value = ((far + _NEAR_MM) / (far - _NEAR_MM),
                                        -2.0 * far * _NEAR_MM / (far - _NEAR_MM))
        self._prog["offset"].value = p.camera_offset_mm
        self._prog["field"].value = (fx_mm, fy_mm)
        lx, ly, lz = p.light_dir
        self._prog["light"].value = (lx, ly, -lz)  # z towards the camera -> away
        self._prog["ambient"].value = p.ambient
        self._prog["diffuse"].value = p.diffuse
        self._prog["albedo"].value = 0
        self._prog["surface"].value = 1
        self._moderngl = moderngl

    def _albedo(self, texture: np.ndarray):
        key = texture.dtype.str
        tex = self._textures.get(key)
        if tex is None:
            TH, TW = self.texture_shape
            tex = self._ctx.texture((TW, TH), 3, dtype="f2" if key == "<f2" else "f4")
            tex.filter = (self._moderngl.LINEAR, self._moderngl.LINEAR)
            tex.repeat_x = tex.repeat_y = False
            self._textures[key] = tex
        tex.write(texture)
        return tex

    def prepare(self, depth) -> PreparedSurface:
        """What :meth:`render` draws of ``depth`` (the normals, vertex depths and quads),
        made without the OpenGL context: call it from any thread, ahead of drawing.

        Parameters
        ----------
        depth : (H, W) float32
            As for :meth:`render`.

        Returns
        -------
        PreparedSurface
            Pass it to :meth:`render` with the same ``depth``.
        """
        z = np.asarray(depth)
        if z.shape != self.depth_shape or z.dtype.kind != "f":
            raise RenderInputError(f"FaceRenderer.prepare: depth is {z.shape} {z.dtype}; "
                                   f"expected {self.depth_shape} float32")
        p = self.params
        px, vz = surface_arrays(z.astype(_F32, copy=False), self._spacing, p.normal_smooth_px,
                                p.mesh_step)
        has = np.isfinite(vz)
        draw = (has[:-1, :-1] & has[1:, :-1] & has[:-1, 1:] & has[1:, 1:]).ravel()
        return PreparedSurface(px, vz, self._quads[draw])

    def _upload_surface(self, z: np.ndarray, pivot: float, ready: PreparedSurface | None
                        ) -> int:
        """Surface texture, vertex depths and quads of one frame; returns index count."""
        ready = self.prepare(z) if ready is None else ready
        self._surface.write(ready.surface)
        vz = ready.vertex_depth
        self._zbuf.write(np.where(np.isfinite(vz), vz, _F32(pivot)).astype(_F32))
        if ready.quads.size:
            self._index.write(ready.quads)
        return int(ready.quads.size)

    # -- drawing -------------------------------------------------------------------
    def render(self, depth, texture, angles=(0.0, 0.0, 0.0), *,
               pivot_depth_mm: float | None = None, translation_mm=(0.0, 0.0, 0.0),
               surface_map=None, prepared: PreparedSurface | None = None) -> np.ndarray:
        """Render one frame.

        Parameters
        ----------
        depth : (H, W) float32
            mm from the capture camera, NaN where there is no surface.
        texture : (TH, TW, 3) float16 or float32
            Linear RGB in 0..1 over the same field as ``depth`` (row 0 at the top).
        angles : (3,) float
            Head rotation yaw, pitch, roll in degrees (see :func:`vss_core.geometry.rotation_matrix`).
        pivot_depth_mm : float, optional
            Depth of the face surface the rotation centre lies
            ``params.head_radius_mm`` behind; by default the median of ``depth``.
            Pass one value for a whole clip to keep the centre still.
        translation_mm : (3,) float
            Head translation applied after the rotation (camera axes, mm).
        surface_map : (A, b, c), optional
            A rigid map ``Q = A (X - c) + c + b`` of the surface points (mm, camera
            coordinates, ``A`` (3, 3) a rotation, ``b`` and ``c`` (3,)) applied before
            the head motion: a head stabilisation
            (:meth:`vss_core.similarity.warp.Stabiliser.surface_map`) drawn by moving
            the mesh instead of resampling the maps.
        prepared : PreparedSurface, optional
            :meth:`prepare` of this ``depth``, made ahead (in another thread).

        Returns
        -------
        (height, width, 3) uint8
            sRGB picture; the background (and the whole frame when ``depth`` is all
            NaN) is ``params.background`` grey.

        Raises
        ------
        RenderInputError
            For a depth map or texture of another shape or a non-float dtype, or
            non-finite angles or pivot depth.
        RenderError
            When the renderer is closed.
        """
        if self._ctx is None:
            raise RenderError("FaceRenderer.render: the renderer is closed")
        p = self.params
        depth = np.asarray(depth)
        if depth.shape != self.depth_shape or depth.dtype.kind != "f":
            raise RenderInputError(f"FaceRenderer.render: depth is {depth.shape} "
                                   f"{depth.dtype}; expected {self.depth_shape} float32")
        texture = np.asarray(texture)
        if texture.shape != self.texture_shape + (3,) or texture.dtype.kind != "f":
            raise RenderInputError(f"FaceRenderer.render: texture is {texture.shape} "
                                   f"{texture.dtype}; expected {self.texture_shape + (3,)} "
                                   "float16 or float32")
        if texture.dtype != np.float16:
            texture = texture.astype(_F32, copy=False)
        texture = np.ascontiguousarray(texture)
        ang = np.asarray(angles, dtype=np.float64)
        if ang.shape != (3,) or not np.isfinite(ang).all():
            raise RenderInputError(f"FaceRenderer.render: angles is {angles!r}; expected 3 "
                                   "finite degrees (yaw, pitch, roll)")
        shift = np.asarray(translation_mm, dtype=np.float64)
        if shift.shape != (3,) or not np.isfinite(shift).all():
            raise RenderInputError(f"FaceRenderer.render: translation_mm is "
                                   f"{translation_mm!r}; expected 3 finite mm (x, y, z)")
        if pivot_depth_mm is not None and (
                isinstance(pivot_depth_mm, bool) or not isinstance(pivot_depth_mm, Real)
                or not math.isfinite(pivot_depth_mm)):
            raise RenderInputError(f"FaceRenderer.render: pivot_depth_mm is "
                                   f"{pivot_depth_mm!r}; expected a finite number")
        if prepared is not None and (not isinstance(prepared, PreparedSurface)
                                     or prepared.surface.shape[:2] != self.depth_shape):
            raise RenderInputError(f"FaceRenderer.render: prepared is {type(prepared).__name__}; "
                                   f"expected FaceRenderer.prepare of a {self.depth_shape} depth")
        z = depth.astype(_F32, copy=False)
        valid = np.isfinite(z)
        pivot = float(pivot_depth_mm) if pivot_depth_mm is not None else \
            float(np.median(z[valid])) if valid.any() else 0.0
        rot = rotation_matrix(ang)
        if surface_map is not None:
            rot, shift = _compose(surface_map, rot, shift,
                                  np.array([0.0, 0.0, pivot + p.head_radius_mm]))
        with self._ctx:  # current in this thread (and the previous context back after)
            mgl = self._moderngl
            fbo = self._fbo_ms or self._fbo
            fbo.use()
            g = p.background
            fbo.clear(g, g, g, 1.0, depth=1.0)
            if valid.any():
                n_index = self._upload_surface(z, pivot, prepared)
                if n_index:
                    self._albedo(texture).use(0)
                    self._surface.use(1)
                    self._prog["rot"].write(rot.T.astype(_F32).tobytes())
                    self._prog["pivot"].value = (0.0, 0.0, pivot + p.head_radius_mm)
                    self._prog["shift"].value = tuple(float(v) for v in shift)
                    ctx = self._ctx
                    ctx.enable(mgl.DEPTH_TEST | mgl.BLEND)
                    ctx.blend_func = mgl.SRC_ALPHA, mgl.ONE_MINUS_SRC_ALPHA
                    self._vao.render(mgl.TRIANGLES, vertices=n_index)
            if self._fbo_ms is not None:
                self._ctx.copy_framebuffer(self._fbo, self._fbo_ms)
            out = np.empty((p.height, p.width, 3), np.uint8)
            self._fbo.read_into(out, components=3, alignment=1)
        return out

    # -- life ----------------------------------------------------------------------
    def close(self) -> None:
        """Release the OpenGL context and everything in it (idempotent)."""
        ctx, self._ctx = self._ctx, None
        if ctx is not None:
            ctx.release()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has run."""
        return self._ctx is None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self):
        p = self.params
        state = "closed" if self.closed else "open"
        return (f"FaceRenderer(depth_shape={self.depth_shape}, texture_shape="
                f"{self.texture_shape}, {p.width}x{p.height}, msaa={p.msaa}, {state})")
