"""`--live`: the run served to Foxglove clients while it drives, read-only, on loopback unless
asked, and never waiting for a viewer; `amr-hil replay LOG --live`.

The clients are the `websockets` package speaking Foxglove's WebSocket protocol v1 by hand
(subprotocol foxglove.sdk.v1), against `amr-hil run` in real time on the embedded pty emulator.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("websockets")
from helpers.paths import ROOT, SHORT_PATH
from helpers.rrd import column, rrd_chunks
from mcap.reader import make_reader
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from amr_hil.cli import main
from amr_hil.live.decode import decoder
from amr_hil.live.errors import LiveError
from amr_hil.live.foxglove_ws import FoxgloveServer
from amr_hil.log import RunLog, pose_from_message
from amr_hil.log import topics as T
from amr_hil.log.writer import ChannelInfo

SUBPROTOCOL = "foxglove.sdk.v1"
_EARLY_STDERR: dict[int, list[str]] = {}
URL_LINE = re.compile(r"live: Foxglove WebSocket server on ws://([\d.]+):(\d+)")
# A patient watchdog: a loaded box can stall the real-time emulator past the default 0.2 s.
PATIENT = ["--set", "board.watchdog_s=0.5", "--set", "board.reply_timeout_s=0.1"]



@contextmanager
def _host(*args: str) -> Iterator[tuple[subprocess.Popen, str, int]]:
    """`amr-hil ARGS` as a subprocess; yields it with the live server's host and port."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "amr_hil", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env=env,
    )
    early: list[str] = []  # stderr read up to the address line, given back by _finish
    _EARLY_STDERR[proc.pid] = early
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # the address goes to stderr: stdout is the run's summary
            early.append(line)
            found = URL_LINE.search(line)
            if found:
                yield proc, found.group(1), int(found.group(2))
                break
        else:
            pytest.fail(f"no live server line; stderr: {''.join(early)}")
    finally:
        try:
            proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()


def _finish(proc: subprocess.Popen) -> tuple[str, str]:
    """stdout and the whole of stderr (with the lines ``_host`` read before the address)."""
    assert proc.stdout is not None and proc.stderr is not None
    # Read through the file objects, not communicate(): _host's line reads buffered some of
    # stderr in its TextIOWrapper, which communicate's raw reads would skip.
    proc.wait(timeout=60)
    out, err = proc.stdout.read(), proc.stderr.read()
    return out, "".join(_EARLY_STDERR.pop(proc.pid, [])) + err


def _ws(host: str, port: int, **kwargs: Any) -> ClientConnection:
    return connect(f"ws://{host}:{port}", subprotocols=[SUBPROTOCOL], open_timeout=10, **kwargs)


def _json(ws: ClientConnection, op: str, timeout: float = 10.0) -> dict[str, Any]:
    """The next JSON message with this op (binary messages before it are skipped)."""
    deadline = time.monotonic() + timeout
    while True:
        frame = ws.recv(timeout=max(0.01, deadline - time.monotonic()))
        if isinstance(frame, str):
            message = json.loads(frame)
            if message["op"] == op:
                return message


def _channels_until(ws: ClientConnection, topic: str) -> dict[str, dict[str, Any]]:
    """Read advertisements until ``topic`` is among them; {topic: channel}."""
    channels: dict[str, dict[str, Any]] = {}
    while topic not in channels:
        for channel in _json(ws, "advertise")["channels"]:
            channels[channel["topic"]] = channel
    return channels


def _info(channel: dict[str, Any]) -> ChannelInfo:
    import base64

    encoding = channel["schemaEncoding"]
    raw = channel["schema"]
    data = base64.b64decode(raw) if encoding in ("protobuf", "flatbuffer") else raw.encode()
    return ChannelInfo(channel["topic"], channel["schemaName"], encoding, data, channel["encoding"])


def _message_data(frame: bytes) -> tuple[int, int, bytes]:
    opcode, sub, log_time = struct.unpack_from("<BIQ", frame)
    assert opcode == 1
    return sub, log_time, frame[13:]


def _listening(port: int) -> list[str]:
    """Local addresses of the sockets listening on TCP ``port`` (kernel's view: /proc/net)."""
    found = []
    for name, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            address, port_hex = fields[1].split(":")
            if fields[3] == "0A" and int(port_hex, 16) == port and len(address) == width:
                if width == 8:
                    found.append(socket.inet_ntoa(bytes.fromhex(address)[::-1]))
                else:
                    found.append(address)
    return found


def _log_messages(file: Path, topic: str) -> dict[int, bytes]:
    with file.open("rb") as fh:
        return {
            message.log_time: message.data
            for _, channel, message in make_reader(fh).iter_messages(topics=[topic])
        }


def _misses(stdout: str) -> int:
    found = re.search(r"deadline misses (\d+)", stdout)
    assert found, stdout
    return int(found.group(1))


@pytest.mark.realtime
@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs /proc/net/tcp")
def test_a_foxglove_client_receives_the_run_as_logged_on_loopback_only(tmp_path: Path) -> None:
    log_file = tmp_path / "live.mcap"
    args = ["run", "--live", "foxglove", "--live-port", "0", "--duration", "3",
            "--log", str(log_file), *PATIENT]  # fmt: skip
    with _host(*args) as (proc, host, port):
        assert host == "127.0.0.1"
        assert _listening(port) == ["127.0.0.1"]  # the kernel's view: loopback only
        with _ws(host, port) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            info = _json(ws, "serverInfo")
            assert info["capabilities"] == []  # nothing to publish, call or set
            channels = _channels_until(ws, T.ODOM)
            odom = channels[T.ODOM]
            subscription = {"id": 7, "channelId": odom["id"]}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [subscription]}))
            received: list[tuple[int, bytes]] = []
            try:
                while True:
                    frame = ws.recv(timeout=30)
                    if isinstance(frame, bytes):
                        sub, log_time, data = _message_data(frame)
                        assert sub == 7
                        received.append((log_time, data))
            except ConnectionClosed:
                pass  # the run ended and closed the server
        out, err = _finish(proc)
    assert proc.returncode == 1, err  # --duration ended it before the path's end
    assert "live foxglove" in out and "1 viewer(s)" in out
    assert len(received) > 50
    logged = _log_messages(log_file, T.ODOM)
    assert all(logged[t] == data for t, data in received)  # the file's very bytes
    decode = decoder(_info(odom))
    by_time = {m.log_time_ns: m.data for m in RunLog(log_file, progress=False).read_all([T.ODOM])}
    for log_time, data in received:
        assert pose_from_message(decode(data)) == pose_from_message(by_time[log_time])


@pytest.mark.realtime
@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs /proc/net/tcp")
def test_live_bind_exposes_the_server_with_a_warning(tmp_path: Path) -> None:
    args = ["run", "--live", "--live-port", "0", "--live-bind", "0.0.0.0", "--duration", "1",
            "--log", str(tmp_path / "l.mcap"), *PATIENT]  # fmt: skip
    with _host(*args) as (proc, host, port):
        assert host == "0.0.0.0"
        assert _listening(port) == ["0.0.0.0"]
        _, err = _finish(proc)
    warning = [line for line in err.splitlines() if "warning" in line]
    assert len(warning) == 1
    assert "anyone who can reach this machine on TCP port" in warning[0]
    assert "cannot command the robot" in warning[0]


@contextmanager
def _stalled_viewer(host: str, port: int) -> Iterator[ClientConnection]:
    """A viewer that subscribes to everything and then never reads: a tiny receive buffer, and
    websockets' client stops reading the socket once one frame waits unread."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect((host, port))
    with _ws(host, port, sock=sock, max_queue=1) as ws:
        _json(ws, "serverInfo")
        channels = _channels_until(ws, T.LOOP_TIMING)
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": c["id"], "channelId": c["id"]} for c in channels.values()]}))  # fmt: skip
        try:
            yield ws
        finally:
            ws.close_socket()


@pytest.mark.realtime
def test_a_stalled_viewer_loses_counted_messages_and_moves_no_deadline(tmp_path: Path) -> None:
    """The same live run with no viewer and with one that stops reading, interleaved twice so
    a change in this shared machine's load hits both alike. The server's own cost (with or
    without viewers) is bench/live.py's to measure; this is about the stalled viewer."""
    common = ["run", "--duration", "4", "--live", "--live-port", "0", *PATIENT]
    alone: list[int] = []
    stalled: list[int] = []
    for i in range(2):
        for viewer, misses in ((False, alone), (True, stalled)):
            log = str(tmp_path / f"{i}{viewer}.mcap")
            with _host(*common, "--log", log) as (proc, host, port), (
                _stalled_viewer(host, port) if viewer else contextlib.nullcontext()
            ):
                out, err = _finish(proc)
            assert proc.returncode == 1, err  # ended by --duration: no watchdog, no link fault
            misses.append(_misses(out))
            live = next(line for line in out.splitlines() if "live foxglove" in line)
            lost = int(re.search(r"(\d+) lost", live).group(1))  # type: ignore[union-attr]
            if viewer:
                assert lost > 0 and "1 viewer(s) too slow" in live, live
            assert ", 0 dropped" in next(ln for ln in out.splitlines() if "  log " in ln)
    # A loop that waited for the viewer would miss nearly every deadline once the viewer's
    # buffers filled (a second or so in: hundreds of misses in 4 s). The margin is for this
    # shared machine, where the same run varies between 5 and 60 misses in 4 s.
    assert sum(stalled) <= 2 * sum(alone) + 20, (stalled, alone)


# -- the server in-process: refusals, late subscribers, handshake ------------------------------


@pytest.fixture
def server() -> Iterator[FoxgloveServer]:
    srv = FoxgloveServer("127.0.0.1", 0).start()
    try:
        yield srv
    finally:
        srv.close(linger_s=0.0)


def _feed_pose(srv: FoxgloveServer, n: int) -> None:
    srv.channel(ChannelInfo(T.ODOM, "foxglove.PoseInFrame", "jsonschema", b"{}", "json"))
    for i in range(n):
        pose = T.pose_in_frame(i * 10_000_000, 0.1 * i, 0.0, 0.0)
        srv.message(T.ODOM, i * 10_000_000, json.dumps(pose).encode())


def test_publishing_and_service_calls_are_refused(server: FoxgloveServer) -> None:
    _feed_pose(server, 1)
    with _ws("127.0.0.1", server.port) as ws:
        _channels_until(ws, T.ODOM)
        ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": 1, "topic": "/cmd_vel", "encoding": "json", "schemaName": "x"}]}))  # fmt: skip
        assert "refused" in _json(ws, "status")["message"]
        ws.send(b"\x01" + struct.pack("<I", 1) + b'{"linear": 1}')  # client message data
        assert "read-only" in _json(ws, "status")["message"]
        ws.send(struct.pack("<BIII", 2, 5, 9, 4) + b"json" + b"{}")  # service call request
        failure = _json(ws, "serviceCallFailure")
        assert (failure["serviceId"], failure["callId"]) == (5, 9)
        ws.send(json.dumps({"op": "setParameters", "parameters": [{"name": "a", "value": 1}]}))
        assert _json(ws, "status")["level"] == 2
    assert server.close(linger_s=0.0).refused == 4


def test_a_late_subscriber_gets_the_last_message_then_the_stream(server: FoxgloveServer) -> None:
    _feed_pose(server, 5)
    with _ws("127.0.0.1", server.port) as ws:
        odom = _channels_until(ws, T.ODOM)[T.ODOM]
        ws.send(json.dumps({"op": "subscribe",
                            "subscriptions": [{"id": 3, "channelId": odom["id"]}]}))  # fmt: skip
        _, log_time, data = _message_data(ws.recv(timeout=5))
        assert log_time == 40_000_000 and pose_from_message(json.loads(data))[0] == 0.4
        server.message(T.ODOM, 50_000_000, b'{"next": 1}')
        assert _message_data(ws.recv(timeout=5))[1:] == (50_000_000, b'{"next": 1}')


@pytest.mark.realtime  # a stalled viewer on a real socket
def test_stats_count_a_slow_viewers_losses_on_the_live_channel() -> None:
    srv = FoxgloveServer("127.0.0.1", 0, viewer_queue=10).start()
    try:
        with _ws("127.0.0.1", srv.port) as watcher:
            stats_channel = _channels_until(watcher, "/live")["/live"]
            watcher.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": stats_channel["id"]}]}))  # fmt: skip
            srv.channel(ChannelInfo(T.LOOP_TIMING, "amr_hil.LoopTiming", "jsonschema", b"{}",
                                    "json"))  # fmt: skip
            stalled = _stalled_viewer("127.0.0.1", srv.port)
            stalled.__enter__()
            payload = b"x" * 4000
            for i in range(400):  # 1.6 MB: far more than the stalled viewer's buffers
                srv.message(T.LOOP_TIMING, i, payload)
            deadline = time.monotonic() + 10
            lost = 0
            while lost == 0 and time.monotonic() < deadline:
                frame = watcher.recv(timeout=5)
                if isinstance(frame, bytes):
                    lost = json.loads(_message_data(frame)[2])["lost"]
            assert lost > 0
            stalled.__exit__(None, None, None)
    finally:
        stats = srv.close(linger_s=0.0)
    assert stats.lost >= lost and stats.lossy_viewers == 1


def test_a_channel_whose_schema_cannot_be_advertised_is_skipped(server: FoxgloveServer) -> None:
    server.channel(ChannelInfo("/bad", "x", "jsonschema", b"\xff\xfe", "json"))
    _feed_pose(server, 1)
    with _ws("127.0.0.1", server.port) as ws:
        topics = set(_channels_until(ws, T.ODOM))
    assert "/bad" not in topics and server.skipped_channels == ["/bad"]


def test_a_client_without_the_foxglove_subprotocol_is_turned_away(server: FoxgloveServer) -> None:
    with pytest.raises(InvalidStatus) as err:
        connect(f"ws://127.0.0.1:{server.port}", subprotocols=["chat"], open_timeout=5)
    assert err.value.response.status_code == 400
    with connect(f"ws://127.0.0.1:{server.port}", subprotocols=["foxglove.websocket.v1"]) as ws:
        assert ws.subprotocol == "foxglove.websocket.v1"
        assert _json(ws, "serverInfo")["name"] == "amr-hil"


def test_without_websockets_live_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "websockets", None)
    monkeypatch.setitem(sys.modules, "websockets.asyncio.server", None)
    with pytest.raises(LiveError, match=r"pip install 'amr-hil\[live\]'"):
        FoxgloveServer("127.0.0.1", 0).start()


def test_a_busy_port_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        status = main(["run", "--lockstep", "--live", "--live-port", str(port),
                       "--log", str(tmp_path / "x.mcap")])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert len(err) == 1 and f"cannot listen on 127.0.0.1:{port}" in err[0], err


def test_run_json_with_live_keeps_stdout_pure_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path_file = tmp_path / "short.toml"
    path_file.write_text(SHORT_PATH)
    status = main(["run", "--lockstep", "--json", "--live", "--live-port", "0", "--path",
                   str(path_file), "--log", str(tmp_path / "x.mcap")])  # fmt: skip
    captured = capsys.readouterr()
    assert status == 0, captured.err
    summary = json.loads(captured.out)  # the address and the live lines are not in it
    assert isinstance(summary, dict) and summary
    assert URL_LINE.search(captured.err)


@pytest.mark.realtime
def test_replay_live_serves_the_recorded_run_from_its_start(tmp_path: Path) -> None:
    path_file = tmp_path / "short.toml"
    path_file.write_text(SHORT_PATH)
    log_file = tmp_path / "lockstep.mcap"
    assert main(["run", "--lockstep", "--path", str(path_file), "--log", str(log_file)]) == 0
    started = time.monotonic()
    with _host("replay", str(log_file), "--live", "--live-port", "0", "--speed", "4") as (
        proc, host, port,
    ):  # fmt: skip
        with _ws(host, port) as ws:
            channels = _channels_until(ws, T.ODOM)
            ids = {c["id"]: topic for topic, c in channels.items()}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": cid, "channelId": cid} for cid in ids]}))  # fmt: skip
            odom: list[tuple[int, bytes]] = []
            try:
                while True:
                    frame = ws.recv(timeout=30)
                    if isinstance(frame, bytes):
                        sub, log_time, data = _message_data(frame)
                        if ids[sub] == T.ODOM:
                            odom.append((log_time, data))
            except ConnectionClosed:
                pass
        out, err = _finish(proc)
    elapsed = time.monotonic() - started
    assert proc.returncode == 0, err
    logged = _log_messages(log_file, T.ODOM)
    assert odom == sorted(logged.items())  # every pose, in order, from the first
    span_s = (max(logged) - min(logged)) * 1e-9
    assert elapsed >= span_s / 4 * 0.9  # played at its pace (x4), not dumped at once
    assert f"replayed {sum(1 for _ in RunLog(log_file).messages())} messages" in out


def test_live_stream_threads_do_not_outlive_the_server() -> None:
    srv = FoxgloveServer("127.0.0.1", 0).start()
    srv.close(linger_s=0.0)
    assert not any(t.name == "live-foxglove" for t in threading.enumerate())


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@pytest.mark.realtime
def test_live_rerun_streams_every_pose_to_a_rerun_viewer(tmp_path: Path) -> None:
    import rerun as rr

    rerun = Path(sys.executable).with_name("rerun")
    if not rerun.exists():
        pytest.skip("the rerun binary of rerun-sdk is not installed beside this interpreter")
    path_file = tmp_path / "left.toml"  # ends 0.2 m to the left (+y): a mirrored y shows
    path_file.write_text(SHORT_PATH.replace("x = 0.3\ny = 0.0\ntheta = 0.0",
                                            "x = 0.3\ny = 0.2\ntheta = 0.6"))  # fmt: skip
    port = _free_port()
    saved = tmp_path / "viewer.rrd"
    # rerun's own gRPC server, headless: it writes what the SDK streams to it into a file.
    viewer = subprocess.Popen([str(rerun), "--save", str(saved), "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        time.sleep(2.0)
        log_file = tmp_path / "run.mcap"
        status = main(["run", "--lockstep", "--path", str(path_file), "--log", str(log_file),
                       "--live", "rerun", "--live-rerun-url",
                       f"rerun+http://127.0.0.1:{port}/proxy"])  # fmt: skip
        assert status == 0
    finally:
        viewer.terminate()
        viewer.wait(timeout=30)
    printed = subprocess.run([str(rerun), "rrd", "print", str(saved)], capture_output=True,
                             text=True, timeout=60).stdout  # fmt: skip
    rows: dict[str, int] = {}
    for count, entity in re.findall(r"with (\d+) rows \([^)]*\) - (\S+)", printed):
        rows[entity] = rows.get(entity, 0) + int(count)
    log = RunLog(log_file, progress=False)
    assert rows["/world/odom/pose"] == len(log.read_all([T.ODOM]))
    assert rows["/controller/errors/a"] == len(log.read_all([T.CONTROLLER]))
    assert rows["/world/path/motions"] == 1  # static: the path, once
    # What the viewer got is in the log's own REP-103 frame: y as logged (never negated), z = 0.
    chunks = rrd_chunks(saved)
    shown = column(chunks["/world/odom/pose"], "Points3D:positions")
    logged = [pose_from_message(m.data) for m in log.read_all([T.ODOM])]
    assert len(shown) == len(logged)
    for (x, y, z), pose in zip(sorted(shown), sorted(logged), strict=True):
        assert (x, y, z) == pytest.approx((pose[0], pose[1], 0.0), abs=1e-5)
    assert max(p[1] for p in shown) > 0.1  # the path goes to +y
    (xyz,) = column(chunks["/world"], "ViewCoordinates:xyz")
    assert bytes(xyz) == bytes(rr.ViewCoordinates.RIGHT_HAND_Z_UP.as_arrow_array().to_pylist()[0])


def _layout_topics(node: Any) -> set[str]:
    """Topics a Foxglove layout names: its 3D panel's topic keys, plot series and log topic."""
    found: set[str] = set()
    if isinstance(node, dict):
        for key, value in node.items():
            if key == "topics" and isinstance(value, dict):
                found |= set(value)
            elif key in ("value", "topicToRender") and isinstance(value, str):
                found.add(value.split(".", 1)[0])
            else:
                found |= _layout_topics(value)
    elif isinstance(node, list):
        for item in node:
            found |= _layout_topics(item)
    return found


def test_the_shipped_foxglove_layout_shows_topics_the_run_serves() -> None:
    from amr_hil.live.foxglove_ws import STATS_TOPIC

    layout = json.loads((ROOT / "docs" / "foxglove_layout.json").read_text(encoding="utf-8"))
    shown = _layout_topics(layout["content"])
    assert {T.ODOM, T.TRUTH, T.CONTROLLER, T.WHEELS_COMMAND, T.LOOP_TIMING, T.LINK,
            T.EVENTS} <= shown  # fmt: skip
    assert shown <= set(T.TOPICS) | {STATS_TOPIC, "/path"}
    assert (ROOT / "docs" / "rerun_blueprint.rbl").read_bytes()[:4] == b"RRF2"
