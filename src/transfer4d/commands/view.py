"""``t4d view OUT``: write the viewer page of a run (``OUT/index.html``) and serve it on 127.0.0.1."""

from __future__ import annotations

from pathlib import Path

import click

from transfer4d.errors import InputError


@click.command("view")
@click.argument("out", type=click.Path(path_type=Path))
@click.option(
    "--port", type=int, default=8765, show_default=True, help="Port on 127.0.0.1 (0 = any free port)."
)
@click.option("--no-browser", is_flag=True, help="Do not open a browser; only print the URL.")
@click.option("--rebuild", is_flag=True, help="Re-export the page data even if it looks up to date.")
@click.option("--max-points", type=int, default=30_000, show_default=True, help="Point-cloud cap per frame.")
@click.option(
    "--max-mesh-vertices",
    type=int,
    default=30_000,
    show_default=True,
    help="Tracked-mesh vertex cap (decimated).",
)
def command(
    out: Path, port: int, no_browser: bool, rebuild: bool, max_points: int, max_mesh_vertices: int
) -> None:
    """Show a run in the browser: input depth + tracked mesh, skeleton, animated target, metrics.

    OUT/index.html also opens straight from disk (no server needed).
    """
    from transfer4d.viewer.page import viewer_is_stale, write_viewer
    from transfer4d.viewer.server import serve

    if not out.is_dir():
        raise InputError(f"{out}: no such output folder (run `t4d run` or a stage first)")
    if not 0 <= port <= 65535:
        raise InputError(f"--port {port}: must be 0–65535")
    if max_points < 1 or max_mesh_vertices < 3:
        raise InputError("--max-points and --max-mesh-vertices must be positive")
    if rebuild or viewer_is_stale(out):
        index = write_viewer(out, max_points=max_points, max_mesh_vertices=max_mesh_vertices)
    else:
        index = out / "index.html"

    def ready(url: str) -> None:
        click.echo(f"viewer: {url}  (also opens from disk: {index.resolve()})")
        click.echo("press Ctrl-C to stop")

    serve(out, port=port, open_browser=not no_browser, on_ready=ready)
