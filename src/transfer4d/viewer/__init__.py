"""The result viewer: a static page per run (``OUT/index.html``), reading artefacts only.

- ``viewer.export.export_viewer_data(out_dir) -> ViewerData``: artefacts → compact binary data
- ``viewer.page.write_viewer(out_dir) -> Path``: writes ``OUT/index.html`` + ``OUT/viewer/`` assets
- ``viewer.server.serve(out_dir, *, port, open_browser)``: ``t4d view``'s server on 127.0.0.1
- ``viewer.screenshot.take_screenshot(out_dir, png)``: headless-Chromium screenshot (docs/viewer.png)
"""
