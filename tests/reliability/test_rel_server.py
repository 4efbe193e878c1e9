"""The server: loopback by default (checked on the bound socket), the record picker cannot read outside its
folders, 50 clients connecting and dropping abruptly leave it serving, a bad record shows an error in the page.

Counts go to test-artifacts/reliability.json (section server)."""

from __future__ import annotations

import os
import socket
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest

from gaudp.errors import BadInputError
from tests.helpers.paths import ROOT
from tests.helpers.processes import CLI, child_env
from tests.helpers.records import tiny_record
from tests.helpers.tally import tally

# Each test serves for a few seconds; a server that stops answering (a blocked readline on its output, a
# connection that never closes) fails here with a traceback instead of holding the run for the global timeout.
pytestmark = pytest.mark.timeout(180)


def _listening(port: int) -> list[str]:
    """Local addresses (hex, as in /proc/net/tcp*) of sockets listening on `port`."""
    out = []
    for f in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(f).read_text().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            parts = ln.split()
            addr, state = parts[1], parts[3]
            if state == "0A" and int(addr.rsplit(":", 1)[1], 16) == port:
                out.append(addr.rsplit(":", 1)[0])
    return out


LOOPBACK = {"0100007F", "00000000000000000000000001000000"}


def test_serve_cli_binds_loopback_by_default(tmp_path: Path) -> None:
    from workbench.app.record_io import save_record

    rec = save_record(tiny_record(), tmp_path / "r.npz")
    proc = subprocess.Popen(
        [*CLI, "serve", "--record", str(rec), "--port", "0", "--max-seconds", "60"],
        cwd=ROOT,
        env=child_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        port = None
        deadline = time.time() + 120
        while time.time() < deadline and port is None:
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "serve exited early"
            if line.startswith("workbench: http://"):
                host, port = line.split("//", 1)[1].strip().rsplit(":", 1)
                port = int(port)
        assert port, "serve never printed its address"
        addrs = _listening(port)
        ok = host == "127.0.0.1" and addrs and set(addrs) <= LOOPBACK
        tally("server", "binds_loopback_by_default", 1, int(bool(ok)))
        assert ok, (host, addrs)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
            assert r.status == 200
    finally:
        os.killpg(proc.pid, 9)
        proc.wait(30)


@pytest.fixture
def served(tmp_path: Path):
    from workbench.app.record_io import save_record
    from workbench.app.server import AppConfig, start_server
    from workbench.commands.serve import list_records

    rec_dir = tmp_path / "recordings"
    rec_dir.mkdir()
    save_record(tiny_record(), rec_dir / "good.npz")
    (rec_dir / "bad.npz").write_bytes(b"PK\x03\x04 this is not a record")
    secret = tmp_path / "secret.npz"
    save_record(tiny_record(T=4), secret)
    (rec_dir / "link_out.npz").symlink_to(secret)
    menu = list_records([rec_dir])
    server, app = start_server(tiny_record(), port=0, config=AppConfig(image_width=32), records=menu)
    app.wait_idle()
    yield server, app, rec_dir, secret
    app.close()
    server.stop()


def test_record_picker_cannot_leave_its_folder(served) -> None:
    from workbench.commands.serve import resolve_in

    server, app, rec_dir, secret = served
    cases, bad = 0, []
    offered = set(app.records.values())
    if any(p.resolve() == secret.resolve() for p in offered):
        bad.append("a symlink out of the folder is offered in the menu")
    cases += 1
    names = [
        "../secret.npz",
        "..",
        str(secret),
        "/etc/passwd",
        "sub/../../secret.npz",
        "link_out.npz",
        "%2e%2e/secret.npz",
        "..%2fsecret.npz",
        "./../secret.npz",
        "",
        "recordings/../../secret.npz",
    ]
    for name in names:
        cases += 1
        try:
            p = resolve_in(rec_dir, name)
        except BadInputError:
            continue
        if not p.is_relative_to(rec_dir.resolve()) or p.resolve() == secret.resolve():
            bad.append(f"resolve_in accepted {name!r} -> {p}")
    # a client sending a dropdown value that was never offered (a crafted message) gets an error, not the file
    for name in ("../secret.npz", str(secret), "recordings/link_out.npz", "%2e%2e%2fsecret.npz"):
        cases += 1
        steps = app.record.num_steps
        app.record_dropdown.value = name
        app._load_selected()
        if app.record.num_steps != steps or "not one of the offered" not in app.rollout_md.content:
            bad.append(f"menu value {name!r} loaded something: {app.rollout_md.content}")
    tally("server", "path_traversal", cases, cases - len(bad))
    assert not bad, bad


def _get(port: int) -> int:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
        return r.status


def test_many_clients_dropping_leave_it_serving_and_bad_record_shows_error(served) -> None:
    import viser
    from websockets.sync.client import connect

    server, app, rec_dir, _ = served
    port = server.get_port()
    proto = [f"viser-v{viser.__version__}"]
    url = f"ws://127.0.0.1:{port}"
    dropped = 0
    for i in range(50):
        if i % 5 == 4:  # a raw TCP client that sends half a request and vanishes
            s = socket.create_connection(("127.0.0.1", port), timeout=5)
            s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: webso")
            s.close()
        else:
            ws = connect(url, subprotocols=proto, open_timeout=10)
            if i % 2:
                ws.recv(timeout=10)  # take part of the scene, then drop
            ws.socket.shutdown(socket.SHUT_RDWR)  # abrupt: no close frame
            ws.socket.close()
        dropped += 1
    checks = {}
    checks["http still answers"] = _get(port) == 200
    with connect(url, subprotocols=proto, open_timeout=10) as ws:
        first = ws.recv(timeout=20)  # viser sends the whole persistent scene as one batch
        checks["new client gets the scene"] = isinstance(first, bytes) and len(first) > 1000
    # a bad record from the menu: error in the page, the old record stays, the server keeps running
    before = app.record
    app.record_dropdown.value = next(k for k in app.records if k.endswith("bad.npz"))
    app._load_selected()
    checks["bad record error shown in page"] = (
        "Could not load" in app.rollout_md.content and "bad.npz" in app.rollout_md.content
    )
    checks["previous record kept"] = app.record is before
    app.goto(1)
    app.wait_idle()
    checks["timeline still renders"] = app.state.step == 1
    checks["http still answers after bad record"] = _get(port) == 200
    app.record_dropdown.value = next(k for k in app.records if k.endswith("good.npz"))
    app._load_selected()
    checks["good record loads after the bad one"] = (
        app.record is not before and "Loaded" in app.rollout_md.content
    )
    tally("server", "clients_drop_and_bad_record", dropped + len(checks), dropped + sum(checks.values()))
    assert all(checks.values()), checks
