"""Render: a depth map and texture in, pictures and video out.

Takes frames (depth in mm, linear RGB texture) and gives sRGB pictures of the
textured surface in 3D (offscreen OpenGL), seeded head motion, H.264 video with
audio, and contact sheets of corpus frames.

Modules: :mod:`~vss_core.render.renderer` (the OpenGL face renderer),
:mod:`~vss_core.render.headmotion` (smooth random head rotations),
:mod:`~vss_core.render.video` (ffmpeg encoding), :mod:`~vss_core.render.preview`
(shaded depth, display conversion, corpus contact sheets).
"""
