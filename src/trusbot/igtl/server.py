"""A TCP server that speaks OpenIGTLink to a navigation client over :class:`BRPController`.

Per client a reader, a worker and a writer thread; one motion thread. The reader
handles STOP and EMERGENCY itself, at once (their ACK before any driver call), ahead
of everything queued; every other message goes to the worker, in order, so a target
being planned never delays a stop. Work read before a STOP or EMERGENCY is not
carried out (its replies say "pre-empted"). Replies go into a bounded per-client
queue, so a slow or stalled client never blocks the robot; one that stops reading is
dropped. Malformed, truncated, oversized or wrong-CRC input is logged and dropped; a
message that arrives too slowly (see :data:`~trusbot.igtl.messages.MIN_BYTES_PER_S`)
closes its link; the server keeps running.

The link (DESIGN.md §9):

- One navigator at a time: while a client is connected, a second connection is
  refused (closed, with a log line), so nobody takes over a robot another navigator
  is driving. With ``allow_takeover`` the newcomer replaces the old client instead,
  and that ends the old session exactly like a lost link.
- A navigator silent for ``idle_timeout_s`` (default 30 s) loses its link, so one
  silent process cannot hold the only link forever; if no message arrives within
  ``heartbeat_s`` (default 10 s) while the robot moves, the motion stops.
- ``allow``: the only client addresses served; listening beyond loopback is refused
  without it.

When a session ends (disconnect, takeover, idle timeout) the controller stops all
motion and forgets the session (:meth:`~trusbot.igtl.brp.BRPController.end_session`).
"""

from __future__ import annotations

import ipaddress
import logging
import math
import queue
import select
import socket
import threading
import time

from ..errors import ConfigError
from .brp import BRPController
from .messages import (MESSAGE_GRACE_S, MIN_BYTES_PER_S, FramingError, MessageError, pack,
                       read_message, status_message)

__all__ = ["BRPServer", "HEARTBEAT_S", "IDLE_TIMEOUT_S", "check_listening", "is_loopback"]

#: Default: motion stops when the navigator has sent nothing for this long during a move, s.
HEARTBEAT_S = 10.0
#: Default: a navigator that has sent nothing for this long loses its link, s.
IDLE_TIMEOUT_S = 30.0
#: Messages a client may have waiting for the worker; beyond, they are dropped (logged).
WORK_QUEUE = 100

log = logging.getLogger("trusbot.igtl")


class _Client:
    def __init__(self, server: BRPServer, sock: socket.socket, address) -> None:
        self.server = server
        self.sock = sock
        self.address = address
        self.outbox: queue.Queue = queue.Queue(maxsize=1000)
        self.work: queue.Queue = queue.Queue(maxsize=WORK_QUEUE)
        self.closed = threading.Event()
        self.last_heard = time.monotonic()
        # one timeout for both directions: reads wake up to check for a stop; a send
        # that cannot proceed for this long means the client has stopped reading
        sock.settimeout(0.5)
        self.reader = threading.Thread(target=self._read_loop, daemon=True, name=f"igtl-read-{address}")
        self.worker = threading.Thread(target=self._work_loop, daemon=True, name=f"igtl-work-{address}")
        self.writer = threading.Thread(target=self._write_loop, daemon=True, name=f"igtl-write-{address}")

    def start(self) -> None:
        self.reader.start()
        self.worker.start()
        self.writer.start()

    def send(self, messages) -> None:
        for m in messages:
            try:
                data = pack(m)
            except Exception as exc:  # one unpackable reply must not end the link
                log.error("could not send %s '%s' to %s: %s", m.message_type, m.device_name,
                          self.address, exc)
                continue
            try:
                self.outbox.put_nowait(data)
            except queue.Full:
                log.warning("client %s is not reading: dropped", self.address)
                self.close()
                return

    def close(self) -> None:
        if self.closed.is_set():
            return
        self.closed.set()
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()
        self.server._client_gone(self)

    def _read_loop(self) -> None:
        controller = self.server.controller
        while not self.closed.is_set():
            try:
                message = read_message(self.sock, body_timeout_s=self.server.message_grace_s,
                                       min_bytes_per_s=self.server.min_bytes_per_s)
            except TimeoutError:
                idle = self.server.idle_timeout_s
                silent = time.monotonic() - self.last_heard
                if idle is not None and silent > idle:
                    log.warning("navigator %s silent for %.1f s (idle timeout %.1f s): link closed",
                                self.address, silent, idle)
                    break
                continue
            except MessageError as exc:
                log.warning("dropped a message from %s: %s", self.address, exc)
                continue
            except FramingError as exc:
                log.warning("closing link to %s: %s", self.address, exc)
                break
            except (ConnectionError, OSError):
                break
            self.last_heard = time.monotonic()
            if controller.urgent(message):  # STOP and EMERGENCY: here and now, before queued work
                self._run(message, early=self.send)
                continue
            try:
                self.work.put_nowait((message, controller.epoch))
            except queue.Full:
                log.warning("dropped %s '%s' from %s: %d messages wait already", message.message_type,
                            message.device_name, self.address, WORK_QUEUE)
        self.close()

    def _run(self, message, **kwargs) -> None:
        try:
            self.send(self.server.controller.handle(message, **kwargs))
        except Exception:  # a bug must not take the server down
            log.exception("error while handling %s '%s'", message.message_type, message.device_name)

    def _work_loop(self) -> None:
        while not self.closed.is_set():
            try:
                message, epoch = self.work.get(timeout=0.2)
            except queue.Empty:
                continue
            self._run(message, epoch=epoch)

    def _write_loop(self) -> None:
        while not self.closed.is_set():
            try:
                data = self.outbox.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                self.sock.sendall(data)
            except OSError:
                break
        self.close()


class BRPServer:
    """Serve :class:`BRPController` on ``host:port`` (loopback by default).

    Parameters
    ----------
    controller : BRPController
    host : str
    port : int
        0 picks a free port (see :attr:`port` after :meth:`start`).
    tick_s : float
        Period of the motion thread, s.
    heartbeat_s : float or None
        Stop motion if the client is silent this long during a move, s (None: off;
        a closed link always stops motion).
    idle_timeout_s : float or None
        Close the link of a client silent this long, s (None: never).
    allow : collection of str, optional
        Client IP addresses served (others are refused); required to listen on an
        address that is not loopback.
    allow_takeover : bool
        Let a new connection replace a connected client (default: refuse it).
    message_grace_s, min_bytes_per_s : float
        A message must arrive whole within ``message_grace_s + body_size /
        min_bytes_per_s`` seconds of its first byte, or its link is closed.
    """

    def __init__(self, controller: BRPController, host: str = "127.0.0.1", port: int = 18944, *,
                 tick_s: float = 0.02, heartbeat_s: float | None = HEARTBEAT_S,
                 idle_timeout_s: float | None = IDLE_TIMEOUT_S, allow=None,
                 allow_takeover: bool = False, message_grace_s: float = MESSAGE_GRACE_S,
                 min_bytes_per_s: float = MIN_BYTES_PER_S) -> None:
        self.allow = check_listening(host, allow)
        self.controller = controller
        self.host, self.port = host, port
        self.tick_s = tick_s
        self.heartbeat_s = heartbeat_s
        self.idle_timeout_s = idle_timeout_s
        self.allow_takeover = allow_takeover
        self.message_grace_s = message_grace_s
        self.min_bytes_per_s = min_bytes_per_s
        self._refused = 0
        self._refusal_logged = -math.inf
        self._stop = threading.Event()
        self._client: _Client | None = None
        self._client_lock = threading.Lock()
        self._listener: socket.socket | None = None
        self._threads: list[threading.Thread] = []

    def start(self) -> BRPServer:
        self.controller.warm_up()  # the first target must not wait for imports
        listener = socket.create_server((self.host, self.port), reuse_port=False)
        listener.settimeout(0.2)
        self._listener = listener
        self.port = listener.getsockname()[1]
        for target, name in ((self._accept_loop, "igtl-accept"), (self._motion_loop, "igtl-motion")):
            t = threading.Thread(target=target, daemon=True, name=name)
            t.start()
            self._threads.append(t)
        log.info("listening on %s:%d", self.host, self.port)
        return self

    def stop(self) -> None:
        self._stop.set()
        with self._client_lock:
            client = self._client
        if client is not None:
            client.close()
        for t in self._threads:
            t.join(timeout=2.0)
        if self._listener is not None:
            self._listener.close()

    def __enter__(self) -> BRPServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def request_stop(self) -> None:
        """Ask :meth:`serve_forever` to return (safe from a signal handler)."""
        self._stop.set()

    def serve_forever(self) -> None:
        """Block until interrupted (Ctrl-C), then stop cleanly."""
        try:
            while not self._stop.is_set():
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    @property
    def connected(self) -> bool:
        with self._client_lock:
            return self._client is not None and not self._client.closed.is_set()

    def _client_gone(self, client: _Client) -> None:
        with self._client_lock:
            if self._client is client:
                self._client = None
                lost = True
            else:
                lost = False
        if lost:
            log.info("client %s disconnected", client.address)
            self.controller.end_session(f"client {client.address} disconnected")

    def _accept_loop(self) -> None:
        listener = self._listener
        if listener is None:  # stopped before the thread ran
            return
        while not self._stop.is_set():
            try:
                sock, address = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                break
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self.allow is not None and _canonical(address[0]) not in self.allow:
                log.warning("refused a connection from %s: not in the allow-list (%s)", address,
                            ", ".join(sorted(self.allow)))
                _refuse(sock, f"refused: {address[0]} is not an allowed navigator")
                continue
            with self._client_lock:
                old = self._client
            if old is not None and not _alive(old):
                old.close()  # its peer is gone; the reader has not noticed yet
                old = None
            if old is not None and not self.allow_takeover:
                self._refused += 1
                now = time.monotonic()
                if now - self._refusal_logged >= 1.0:  # a client that retries at once must not flood the log
                    log.warning("refused a connection from %s: navigator %s is connected (one navigator "
                                "at a time; serve --allow-takeover lets a new one replace it)%s", address,
                                old.address, f"; {self._refused} refusals" if self._refused > 1 else "")
                    self._refusal_logged, self._refused = now, 0
                _refuse(sock, f"refused: navigator {old.address} is connected")
                continue
            client = _Client(self, sock, address)
            with self._client_lock:
                old, self._client = self._client, client
            if old is not None:
                if self.allow_takeover and _alive(old):
                    log.warning("new client %s takes over from %s (--allow-takeover)", address, old.address)
                else:  # the old link was closing (its reader had not yet said so): no takeover
                    log.info("client %s closed; %s connects", old.address, address)
                old.closed.set()
                try:
                    old.sock.close()
                except OSError:
                    pass
                self.controller.end_session(f"client {old.address} replaced by {address}")
            log.info("client %s connected", address)
            client.start()

    def _motion_loop(self) -> None:
        last = time.monotonic()
        failing = False
        while not self._stop.is_set():
            time.sleep(self.tick_s)
            now = time.monotonic()
            dt, last = now - last, now
            with self._client_lock:
                client = self._client
            if (self.heartbeat_s is not None and client is not None
                    and now - client.last_heard > self.heartbeat_s):
                self.controller.link_lost()
            try:
                out = self.controller.tick(dt)
            except Exception:  # a bug: nobody watches the motion any more, so stop it
                if not failing:  # once, not every tick
                    log.exception("motion tick failed: stopping the robot")
                failing = True
                self._stop_robot()
                continue
            failing = False
            if out and client is not None and not client.closed.is_set():
                client.send(out)


    def _stop_robot(self) -> None:
        try:
            with self.controller.lock:
                self.controller.robot.stop()
                self.controller._cancel_motion()
        except Exception:
            log.exception("could not stop the robot")


def check_listening(host: str, allow) -> frozenset[str] | None:
    """The allow-list's IP addresses (None: no list); refuse to listen beyond loopback without one.

    Raises
    ------
    ConfigError
        ``host`` is not loopback and ``allow`` is empty, or an allowed name does not resolve.
    """
    addresses = None if allow is None else frozenset(ip for a in allow for ip in _addresses(a))
    if not is_loopback(host) and not addresses:
        raise ConfigError(f"listening on {host} (beyond this machine) needs an allow-list of the "
                          "navigators' addresses (--allow HOST): refused")
    return addresses


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) is this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _addresses(host: str) -> set[str]:
    """The IP addresses of ``host`` (an address or a name), canonical; ConfigError if none."""
    try:
        infos = socket.getaddrinfo(host, None, proto=socket.IPPROTO_TCP)
    except (OSError, UnicodeError) as exc:
        raise ConfigError(f"allowed navigator {host!r}: cannot resolve it ({exc})") from None
    return {_canonical(str(info[4][0])) for info in infos}


def _canonical(address: str) -> str:
    try:
        ip = ipaddress.ip_address(address)
    except ValueError:
        return address
    mapped = getattr(ip, "ipv4_mapped", None)
    return str(mapped or ip)


def _alive(client: _Client) -> bool:
    """Whether a client's link is still open (a closed peer reads as end-of-file)."""
    if client.closed.is_set():
        return False
    try:
        readable, _, _ = select.select([client.sock], [], [], 0)
        if not readable:
            return True
        return bool(client.sock.recv(1, socket.MSG_PEEK))
    except (OSError, ValueError):
        return False


def _refuse(sock: socket.socket, reason: str) -> None:
    """Tell a refused newcomer why (best effort), then close its link."""
    try:
        sock.settimeout(0.5)
        sock.sendall(pack(status_message("CONNECTION", 5, "ACCESS_DENIED", reason)))
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    sock.close()
