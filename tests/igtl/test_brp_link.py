"""The navigation link (issue 19, case 8 and the lesser log line): idle timeout, heartbeat on by
default, an allow-list, no listening beyond loopback without one, no false takeover line."""

import logging
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

pyigtl = pytest.importorskip("pyigtl")

from test_brp_server import Nav, _raw, served  # noqa: E402
from trusbot.cli import main  # noqa: E402
from trusbot.errors import ConfigError  # noqa: E402
from trusbot.igtl import BRPController, BRPServer, Status  # noqa: E402
from trusbot.igtl.server import HEARTBEAT_S, IDLE_TIMEOUT_S, check_listening  # noqa: E402
from trusbot.twin import VirtualRobot, WallClock  # noqa: E402
from waiting import wait_until  # noqa: E402


def _controller():
    return BRPController(VirtualRobot(scenario="ideal", rng=2, clock=WallClock(speed=400.0)))


def test_a_silent_navigator_loses_the_link_after_the_idle_timeout(caplog):
    """Case 8: one silent local process held the only link for >= 60 s (15 of 15 newcomers refused)."""
    with caplog.at_level(logging.INFO, logger="trusbot.igtl"), \
            BRPServer(_controller(), port=0, tick_s=0.005, idle_timeout_s=0.5) as server:
        silent = _raw(server.port)  # connects and says nothing
        wait_until(lambda: server.connected, 5.0, "the silent client connected")
        wait_until(lambda: not server.connected, 10.0, "the silent client dropped")
        assert wait_until(lambda: served(server.port), 5.0, "a newcomer served")
        silent.close()
    assert "idle timeout" in caplog.text


def _talk(server, idle_s):
    """Talk for twice ``idle_s``, a message every ~idle_s / 6; the longest gap between two sends, s."""
    nav = Nav(server.port)
    try:
        sent = []
        while not sent or sent[-1] - sent[0] < 2 * idle_s:
            sent.append(time.monotonic())
            nav.query("CURRENT_STATUS")
            assert nav.wait("UNDEFINED").code == Status.OK, "the link was dropped while talking"
            nav.client.wait_for_message("never", idle_s / 6)
        assert server.connected
        return max(np.diff(sent))
    finally:
        nav.close()


def test_a_navigator_that_talks_keeps_its_link():
    """Its link outlives the idle timeout. A try in which this process itself stalled for half the
    idle timeout between two sends (a loaded machine) proves nothing: it is tried again."""
    idle = 0.6
    for _ in range(5):
        with BRPServer(_controller(), port=0, tick_s=0.005, idle_timeout_s=idle) as server:
            if _talk(server, idle) < idle / 2:
                return
    pytest.fail("this process never talked without stalling for half the idle timeout in five tries")


def test_heartbeat_and_idle_timeout_are_on_by_default():
    server = BRPServer(_controller(), port=0)
    assert (server.heartbeat_s, server.idle_timeout_s) == (HEARTBEAT_S, IDLE_TIMEOUT_S) == (10.0, 30.0)
    from trusbot.cli import _parser
    args = _parser().parse_args(["serve"])
    assert (args.heartbeat_s, args.idle_timeout_s) == (HEARTBEAT_S, IDLE_TIMEOUT_S)


def test_the_allow_list_refuses_other_addresses():
    with BRPServer(_controller(), port=0, allow=["127.0.0.2"]) as server:
        s = _raw(server.port)
        s.settimeout(3)
        data = s.recv(4096)
        assert b"not an allowed navigator" in data
        s.close()
        assert not server.connected
    with BRPServer(_controller(), port=0, allow=["127.0.0.1"]) as server:
        assert wait_until(lambda: served(server.port), 10.0, "the allowed navigator served")  # 1 s a try


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.10"])
def test_listening_beyond_loopback_needs_an_allow_list(host):
    with pytest.raises(ConfigError, match="--allow HOST"):
        BRPServer(_controller(), host, 0)
    assert check_listening(host, ["127.0.0.1"]) == frozenset({"127.0.0.1"})
    assert check_listening("127.0.0.1", None) is None and check_listening("localhost", None) is None


def test_serve_beyond_loopback_without_allow_exits_2_before_opening_anything(capsys, monkeypatch):
    def never(*args, **kwargs):
        raise AssertionError("serve listened")
    monkeypatch.setattr(socket, "create_server", never)  # a regression fails here, never binds
    assert main(["serve", "--host", "0.0.0.0", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert "--allow HOST" in err and "0.0.0.0" in err and "Traceback" not in err


def test_serve_cli_refuses_an_allowed_name_that_does_not_resolve():
    r = subprocess.run([sys.executable, "-m", "trusbot", "serve", "--port", "0", "--allow", "no such host!"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "cannot resolve" in r.stderr and "Traceback" not in r.stderr


def test_a_link_closing_as_a_newcomer_connects_is_no_takeover(caplog):
    """Lesser: 'takes over (--allow-takeover)' was logged without that flag (a closing link raced)."""
    with caplog.at_level(logging.INFO, logger="trusbot.igtl"), \
            BRPServer(_controller(), port=0, tick_s=0.005) as server:
        first = Nav(server.port)
        wait_until(lambda: server.connected, 5.0, "the first navigator connected")
        old = server._client
        old.closed.set()  # its reader is closing it: closed, not yet gone from the server
        first.close()
        second = Nav(server.port)
        try:
            wait_until(lambda: server._client is not None and server._client is not old, 5.0, "the newcomer")
            second.query("CURRENT_STATUS")
            assert second.wait("UNDEFINED").code == Status.OK
        finally:
            second.close()
    assert "takes over" not in caplog.text and "--allow-takeover)" not in caplog.text


def test_loopback_helpers():
    from trusbot.igtl.server import is_loopback
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback(socket.gethostname() + ".invalid")
