"""``vger view``: an interactive 3D page (viser) of a run folder, served until Ctrl-C."""

from __future__ import annotations

import logging
import signal
import threading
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
    # A process started in the background by a non-interactive shell (``vger view ... &``, CI)
    # inherits SIGINT ignored, and Python then never raises KeyboardInterrupt: the page would
    # outlive every Ctrl-C and SIGINT. "Served until Ctrl-C" is the contract, so restore it.
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    server = serve_viewer(run_dir, host, port, open_browser, resolution=resolution, data=data)
    try:
        _LOG.info(f"vger view: open {viewer_url(server)}  (Ctrl-C to stop)")
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        _LOG.info("vger view: stopped")
    finally:
        server.stop()


__all__ = ["view_command"]
