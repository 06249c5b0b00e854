"""Build hook of the vss wheel: three.js, which the web viewer serves to the browser, is
vendored into the package (``vss_core/viewer/vendor/three``) from the npm package that
``package-lock.json`` pins (``npm ci`` puts it in ``node_modules/three``), with its
licence.  The checkout itself serves it from ``node_modules`` (an editable install)."""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
THREE = ROOT / "node_modules" / "three"
#: the files the viewer loads (index.html's import map and modulepreloads)
THREE_FILES = ("LICENSE", "package.json", "build/three.module.js", "build/three.core.js",
               "examples/jsm/controls/OrbitControls.js")


class VendorThree(build_py):
    """``build_py`` that copies :data:`THREE_FILES` into the built package."""

    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return  # an editable install serves node_modules/three of the checkout
        missing = [f for f in THREE_FILES if not (THREE / f).is_file()]
        if missing:
            raise SystemExit(f"{THREE}: three.js files missing ({', '.join(missing)}); run "
                             "'npm ci' in the checkout first ('make setup' does)")
        dst = Path(self.build_lib) / "vss_core" / "viewer" / "vendor" / "three"
        for f in THREE_FILES:
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            self.copy_file(str(THREE / f), str(dst / f), preserve_mode=False)


setup(cmdclass={"build_py": VendorThree})
