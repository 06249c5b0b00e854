"""Round trip of ``vss import-meshes`` at full size, with a contact sheet (issue 25).

The rig's face at 60 fps (200x200 depth, 512x512 texture, its default sensor noise or
none) is exported as per-frame OBJ scans and as template + ``(T, V, 3)`` vertex array
(:mod:`vss_core.rig.meshes`), imported at 25 fps with ``placement="keep"``, and compared
with the rig's own frames at the instants both rates share (every 0.2 s): median depth
error (mm) and texture PSNR (dB) inside the face (depth pixels valid in both with a
valid 3x3 neighbourhood, and the texture pixels over them).  The contact sheet shows,
for a few of those instants, the rig's frame above the imported ones (shaded depth,
texture).

    python bench/import_roundtrip.py --out /tmp/vss-meshes   # prints figures, writes
                                                            # roundtrip.json, contact_sheet.png
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _face(rig_depth, depth, texture_rows):
    from scipy import ndimage
    inner = ndimage.binary_erosion(np.isfinite(rig_depth) & np.isfinite(depth), np.ones((3, 3)))
    idx = np.floor((np.arange(texture_rows) + 0.5) * rig_depth.shape[0] / texture_rows)
    idx = idx.astype(int)
    return inner, inner[idx][:, idx]


def main(argv=None) -> dict:
    from vss_core.capture.meshimport import MeshImportParams, import_meshes
    from vss_core.capture.session import open_session
    from vss_core.render.preview import shade_depth, to_display
    from vss_core.rig.face import FaceModel
    from vss_core.rig.meshes import write_mesh_registered, write_mesh_scans
    from vss_core.rig.params import RigParams
    from vss_core.rig.session import make_session

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("/tmp/vss-meshes"))
    ap.add_argument("--frames", type=int, default=60, help="Source frames at 60 fps.")
    a = ap.parse_args(argv)
    shutil.rmtree(a.out, ignore_errors=True)
    a.out.mkdir(parents=True)
    keep = MeshImportParams(placement="keep")
    figures, sheet = {}, {}
    for noise in ("noise-free", "rig noise"):
        kw = {} if noise == "rig noise" else {"depth_noise_mm": 0.0, "spike_rate": 0.0,
                                                "texture_noise": 0.0}
        rig = RigParams(fps=60.0, **kw)
        model, script = FaceModel(rig, 0), make_session(rig, 3, 1)
        for route, write in (("scans", write_mesh_scans), ("registered", write_mesh_registered)):
            src = a.out / f"{route}-{noise.replace(' ', '-')}"
            write(src, script, model, n_frames=a.frames)
            rep = import_meshes(src, src.with_name(src.name + "-session"), params=keep,
                                num_workers=2)
            s = open_session(rep.out)
            errs, psnrs = [], []
            for k in range(0, s.n_frames, 5):
                n = k * 12 // 5
                rd, rt = next(script.frames(n, n + 1, model))
                d, t = s.read_frames(k, k + 1, "float32")
                inner, tin = _face(rd, d[0], rt.shape[0])
                errs.append(float(np.median(np.abs(rd - d[0])[inner])))
                psnrs.append(float(10 * np.log10(1 / np.mean((rt[tin] - t[0][tin]) ** 2))))
                if noise == "rig noise" and k in (0, 10, 20):
                    sheet.setdefault(k, {"rig": (rd, rt)})[route] = (d[0], t[0])
            figures[f"{route}, {noise}"] = {
                "median_depth_error_mm_max": max(errs), "psnr_db_min": min(psnrs),
                "instants": len(errs), "frames": s.n_frames}
            print(f"{route:10s} {noise:10s}: median depth error <= {max(errs):.3f} mm, "
                  f"texture PSNR >= {min(psnrs):.1f} dB at {len(errs)} instants", flush=True)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    cmap = matplotlib.colormaps["gray"].with_extremes(bad=(0.15, 0.2, 0.35))
    ks = sorted(sheet)
    rows = [("rig", "rig's own frame"), ("scans", "imported OBJ scans"),
            ("registered", "imported template + .npy")]
    fig, axes = plt.subplots(len(rows), 2 * len(ks), figsize=(2.3 * 2 * len(ks), 2.5 * 3),
                             squeeze=False)
    for c, k in enumerate(ks):
        for r, (key, title) in enumerate(rows):
            d, t = sheet[k][key]
            axes[r, 2 * c].imshow(shade_depth(d), cmap=cmap, vmin=0, vmax=1)
            axes[r, 2 * c + 1].imshow(to_display(t))
            axes[r, 2 * c].set_title(f"{title}\nt = {k / 25:.2f} s depth", fontsize=7)
            axes[r, 2 * c + 1].set_title("texture", fontsize=7)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("vss import-meshes: the rig at 60 fps, imported at 25 fps (rig noise)",
                 fontsize=10)
    fig.tight_layout()
    png = a.out / "contact_sheet.png"
    fig.savefig(png, dpi=90)
    plt.close(fig)
    (a.out / "roundtrip.json").write_text(json.dumps(figures, indent=2))
    print(f"contact sheet: {png}")
    return figures


if __name__ == "__main__":
    main()
