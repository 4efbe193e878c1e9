"""Bind the viser server with nothing heavy imported: the page is up while torch and the record load."""

from __future__ import annotations


def make_server(host: str = "127.0.0.1", port: int = 8080):
    """viser on host:port; it moves to the next free port if busy, so read server.get_port()."""
    import viser

    server = viser.ViserServer(host=host, port=port, verbose=False)
    server.gui.set_panel_label("GauDP workbench")
    return server
