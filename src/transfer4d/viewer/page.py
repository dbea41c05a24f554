"""Write ``OUT/index.html`` and its assets: the static viewer page for a run's output folder.

Layout written into OUT::

    index.html            page (opens from disk or from ``t4d view``'s server)
    viewer/viewer.css
    viewer/t4d-viewer.js  three.js + GLTFLoader + OrbitControls + the viewer, one classic script (IIFE)
    viewer/data.js        the run's data (``export.py``), one classic script with base64 blobs

Classic scripts (no ES modules, no ``fetch``) are what makes the page work from ``file://``.
The viewer script is bundled by esbuild from ``static/main.js`` and three.js in ``node_modules`` (both
installed from npm at set-up: ``npm ci``) into ``static/t4d-viewer.bundle.js``; ``ensure_bundle`` rebuilds it
when a source is newer and esbuild is there. Build it by hand with ``python -m transfer4d.viewer.page``.
"""

from __future__ import annotations

import html
import logging
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from transfer4d.artefacts import atomic_path
from transfer4d.errors import InputError
from transfer4d.viewer.export import (
    DEFAULT_MAX_MESH_VERTICES,
    DEFAULT_MAX_POINTS,
    data_script,
    export_viewer_data,
)

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
BUNDLE = STATIC / "t4d-viewer.bundle.js"
SOURCES = ("main.js", "plots.js")
REPO_ROOT = Path(__file__).resolve().parents[3]  # src/transfer4d/viewer/page.py → repository root
ARTEFACTS = (
    "capture.json",
    "track.npz",
    "skeleton.npz",
    "result.glb",
    *(f"{s}_metrics.json" for s in ("track", "skeleton", "transfer")),
)


class BundleError(InputError):
    """The viewer script cannot be built (no node_modules/three or esbuild) and none is prebuilt."""


def node_modules() -> Path:
    """The ``node_modules`` folder with three.js and esbuild (``$T4D_NODE_MODULES`` or the repository's)."""
    return Path(os.environ.get("T4D_NODE_MODULES", REPO_ROOT / "node_modules"))


def esbuild_command(outfile: Path = BUNDLE) -> list[str]:
    """The esbuild command line that bundles the viewer into ``outfile``."""
    exe = node_modules() / ".bin" / "esbuild"
    return [
        str(exe),
        str(STATIC / "main.js"),
        "--bundle",
        "--format=iife",
        "--minify",
        "--target=es2020",
        "--legal-comments=none",
        "--log-level=warning",
        f"--outfile={outfile}",
    ]


def bundle_is_stale() -> bool:
    """True when the bundle is missing or older than a viewer source or the installed three.js."""
    if not BUNDLE.is_file():
        return True
    inputs = [STATIC / s for s in SOURCES] + [node_modules() / "three" / "package.json"]
    newest = max((p.stat().st_mtime for p in inputs if p.exists()), default=0.0)
    return BUNDLE.stat().st_mtime < newest


def build_bundle() -> Path:
    """Bundle main.js + three.js into ``static/t4d-viewer.bundle.js`` with esbuild; return its path."""
    nm = node_modules()
    if not (nm / "three" / "package.json").is_file():
        raise BundleError(
            f"{nm}/three: three.js is not installed; run `npm ci` (or `make setup`) in {REPO_ROOT}"
        )
    # build beside the bundle, then rename: parallel test workers never read a half-written bundle
    fd, tmp = tempfile.mkstemp(prefix=".t4d-viewer.", suffix=".js", dir=STATIC)
    os.close(fd)
    try:
        cmd = esbuild_command(Path(tmp))
        if not Path(cmd[0]).exists():
            raise BundleError(
                f"{cmd[0]}: esbuild is not installed; run `npm ci` (or `make setup`) in {REPO_ROOT}"
            )
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO_ROOT, check=False)
        if proc.returncode != 0:
            raise BundleError(f"{STATIC / 'main.js'}: esbuild failed: {proc.stderr.strip()[:2000]}")
        os.chmod(tmp, 0o644)
        os.replace(tmp, BUNDLE)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    log.info("built %s (%.0f kB)", BUNDLE, BUNDLE.stat().st_size / 1e3)
    return BUNDLE


def ensure_bundle() -> Path:
    """The viewer bundle, rebuilt first if it is stale and esbuild is available."""
    if bundle_is_stale():
        try:
            return build_bundle()
        except BundleError:
            if BUNDLE.is_file():
                log.warning(
                    "viewer bundle may be out of date and cannot be rebuilt (no esbuild): using it as is"
                )
                return BUNDLE
            raise
    return BUNDLE


def _write_atomic(path: Path, data: bytes | str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)


def write_viewer(
    out_dir: str | os.PathLike,
    *,
    max_points: int = DEFAULT_MAX_POINTS,
    max_mesh_vertices: int = DEFAULT_MAX_MESH_VERTICES,
) -> Path:
    """Export the run's data and write the viewer page into ``out_dir``; returns ``OUT/index.html``.

    Every file is written atomically. If the viewer script cannot be built (no three.js/esbuild installed),
    the data and the page are still written and the page says what to install; ``BundleError`` is logged.
    """
    out = Path(out_dir)
    data = export_viewer_data(out, max_points=max_points, max_mesh_vertices=max_mesh_vertices)
    viewer = out / "viewer"
    _write_atomic(viewer / "data.js", data_script(data))
    _write_atomic(viewer / "viewer.css", (STATIC / "viewer.css").read_bytes())
    try:
        bundle = ensure_bundle()
        _write_atomic(viewer / "t4d-viewer.js", bundle.read_bytes())
    except BundleError as exc:
        log.error("%s — the page will only show this message", exc)
        message = f"document.getElementById('boot').textContent = {str(exc)!r};\n"
        _write_atomic(viewer / "t4d-viewer.js", message)
    title = html.escape(str(data.meta.get("title", "")))
    page = (STATIC / "index.html").read_text(encoding="utf-8").replace("{{TITLE}}", title)
    index = out / "index.html"
    _write_atomic(index, page)
    for key in sorted(data.blobs):
        log.debug("viewer blob %s: %.1f kB", key, len(data.blobs[key]) / 1e3)
    log.info("wrote %s (%s)", index, ", ".join(data.meta.get("missing", [])) or "all artefacts shown")
    return index


def viewer_is_stale(out_dir: str | os.PathLike) -> bool:
    """True when ``OUT/index.html`` or its data is missing or older than an artefact or the bundle."""
    out = Path(out_dir)
    written = [out / "index.html", out / "viewer" / "data.js", out / "viewer" / "t4d-viewer.js"]
    if not all(p.is_file() for p in written):
        return True
    oldest = min(p.stat().st_mtime for p in written)
    inputs = [out / a for a in ARTEFACTS] + [BUNDLE, STATIC / "index.html", STATIC / "viewer.css"]
    return any(p.is_file() and p.stat().st_mtime > oldest for p in inputs)


def main(argv: list[str] | None = None) -> int:
    """``python -m transfer4d.viewer.page [OUT]``: build the viewer bundle (and the page of OUT if given)."""
    argv = sys.argv[1:] if argv is None else argv
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        bundle = build_bundle()
        for out in argv:
            write_viewer(out)
    except InputError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    sys.stdout.write(f"{bundle} ({bundle.stat().st_size / 1e3:.0f} kB)\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
