"""``vger view``: an interactive 3D page (viser) of a run folder, served until Ctrl-C."""

from __future__ import annotations

import logging
import time

from vger_jax.viz.viewer import GRID_RESOLUTION, load_view_data, serve_viewer, viewer_url

_LOG = logging.getLogger(__name__)


def view_command(
    run_dir, host: str = "127.0.0.1", port: int = 8080, open_browser: bool = False, *, resolution: int = GRID_RESOLUTION
) -> None:
    """Reads ``run_dir`` (a run folder, or a bare fit/rollout/arm folder), prints what it shows,
    and serves the page until Ctrl-C. Reads only: takes no lock, writes nothing."""
    data = load_view_data(run_dir)
    _LOG.info(f"vger view: {data.root}: {', '.join(data.parts())}" + (" [SYNTHETIC]" if data.synthetic else ""))
    for note in data.notes:
        _LOG.info(f"  {note}")
    server = serve_viewer(run_dir, host, port, open_browser, resolution=resolution, data=data)
    try:
        _LOG.info(f"vger view: open {viewer_url(server)}  (Ctrl-C to stop)")
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        _LOG.info("vger view: stopped")
    finally:
        server.stop()


__all__ = ["view_command"]
