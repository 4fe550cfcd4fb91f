"""The view's feed and server: never in a procedure's way, read-only, offline, clear about bad ports."""

import json
import socket
import urllib.error
import urllib.request
import warnings
from pathlib import Path

import pytest

from tunekit.events import publish, watching
from tunekit.view.feed import INTAKE, Feed
from tunekit.view.server import ViewPortError, ViewServer


def get(url: str, host: str | None = None, method: str = "GET"):
    request = urllib.request.Request(url, method=method, headers={"Host": host} if host else {})
    try:
        with urllib.request.urlopen(request, timeout=30) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()


def test_a_full_intake_drops_the_oldest_arrivals_and_the_page_is_told():
    feed = Feed()  # no drain thread: everything piles up, as when it is starved
    for i in range(INTAKE + 10):
        feed.watch("train.row", {"type": "episode", "episode": i + 1, "env_steps": i, "steps": 1, "return": 0.0,
                                 "success": True})
    feed.drain_now()
    assert feed.dropped == 10
    assert feed.episodes["episode"][0] == 11 and feed.episodes["episode"][-1] == INTAKE + 10
    assert feed.snapshot()["dropped"] == 10


def test_a_watcher_that_fails_is_told_nothing_more_and_the_procedure_goes_on():
    calls = []

    def broken(kind, payload):
        calls.append(kind)
        raise RuntimeError("the page went away")

    with watching(broken), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        publish("apply.sweep", {})
        publish("apply.sweep", {})
    assert calls == ["apply.sweep"]
    assert len(caught) == 1 and "told nothing more" in str(caught[0].message)


@pytest.fixture
def server():
    feed = Feed().start()
    with ViewServer(feed, port=0) as running:
        yield running
    feed.stop()


def test_the_server_is_read_only(server):
    for method in ("POST", "PUT", "DELETE", "PATCH"):
        status, _ = get(server.url + "api/state", method=method)
        assert status == 405, method
    status, body = get(server.url + "api/state")
    assert status == 200 and json.loads(body)["status"] == {"state": "waiting"}


def test_the_page_loads_nothing_from_the_internet(server):
    status, page = get(server.url)
    assert status == 200
    for asset in ("/assets/view.js", "/assets/view.css", "/assets/plotly.min.js"):
        assert asset.encode() in page
    import plotly

    status, bundle = get(server.url + "assets/plotly.min.js")
    assert status == 200 and bundle == (Path(plotly.__file__).parent / "package_data" / "plotly.min.js").read_bytes()
    for name in ("index.html", "view.js", "view.css"):
        source = (Path(__file__).parents[2] / "tunekit" / "view" / "static" / name).read_text()
        assert "http://" not in source and "https://" not in source, name


def test_a_request_for_another_host_name_is_refused(server):
    """A page elsewhere cannot read the view through a name that resolves to 127.0.0.1 (DNS rebinding)."""
    assert get(server.url + "api/state", host=f"attacker.example:{server.port}")[0] == 421
    assert get(server.url + "api/state", host=f"localhost:{server.port}")[0] == 200


def test_a_port_in_use_is_one_clear_error_naming_it():
    feed = Feed()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        with pytest.raises(ViewPortError, match=f"127.0.0.1:{port}: the port is in use"):
            ViewServer(feed, port=port).start()


def test_a_browser_that_disconnects_ends_only_its_own_stream(server):
    feed = server.feed
    with socket.create_connection(("127.0.0.1", server.port)) as conn:
        conn.sendall(b"GET /api/events?after=0 HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        assert b"text/event-stream" in conn.recv(4096)
    # gone: the next events find the socket closed; the feed and the server go on
    for step in range(1, 200):
        feed.watch("apply.sweep", {"step": step, "action": [0.0], "margin_db": -1.0, "worst_return_loss_db": 10.0,
                                   "trace": None})
    feed.drain_now()
    status, body = get(server.url + "api/state")
    assert status == 200 and json.loads(body)["steps"]["step"][-1] == 199


def test_the_events_stream_carries_what_the_procedure_publishes(server):
    with watching(server.feed.watch):
        publish("apply.start", {"spec": {"passband_mhz": [731.0, 747.0], "return_loss_db": 20.0}, "budget": 5,
                                "screw_names": ["R1"], "screw_low": [-3.0], "screw_high": [3.0]})
        publish("apply.sweep", {"step": 1, "action": [0.1], "margin_db": float("nan"), "worst_return_loss_db": 19.0,
                                "positions": [0.1], "trace": {"f_mhz": [730.0, 740.0], "s11_db": [-3.0, -19.0],
                                                              "s21_db": None, "worst": {"f_mhz": 740.0, "db": -19.0}}})
    server.feed.drain_now()
    with urllib.request.urlopen(server.url + "api/events?after=0", timeout=30) as stream:
        lines = []
        while len([l for l in lines if l.startswith(b"data:")]) < 3:
            lines.append(stream.readline().strip())
    events = [json.loads(l[5:]) for l in lines if l.startswith(b"data:")]
    assert [e["type"] for e in events] == ["meta", "sweep", "step"]
    assert events[1]["sweep"]["margin_db"] is None  # NaN is no JSON: the page is told "unknown"
    assert events[2]["step"]["worst_return_loss_db"] == 19.0


def test_apply_with_a_view_on_a_port_in_use_stops_before_anything_moves(run_dir, bench_file, loop, tmp_path):
    from click.testing import CliRunner

    from tunekit.cli import cli

    lines = len(loop.robot.lines)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        result = CliRunner().invoke(cli, ["apply", str(run_dir), "--bench", str(bench_file), "--out", str(tmp_path / "a"),
                                          "--view", "--view-port", str(port)])
    assert result.exit_code == 2 and f"127.0.0.1:{port}: the port is in use" in result.output
    assert len(loop.robot.lines) == lines and not (tmp_path / "a").exists()


def test_apply_with_a_view_tunes_as_without_one(run_dir, bench_file, loop, tmp_path):
    from click.testing import CliRunner

    from tunekit.cli import cli

    result = CliRunner().invoke(cli, ["apply", str(run_dir), "--bench", str(bench_file), "--out", str(tmp_path / "v"),
                                      "--view", "--view-port", "0"])
    assert result.exit_code == 0, result.output
    assert "view: http://127.0.0.1:" in result.output
    assert json.loads((tmp_path / "v" / "report.json").read_text())["status"] == "tuned"
