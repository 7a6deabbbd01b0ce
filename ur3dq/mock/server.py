"""Sockets and timing of the mock controller: one I/O thread for all ports.

:class:`Server` listens on 30001 (primary), 30002 (secondary), 30003
(real-time), 30004 (RTDE) and 29999 (dashboard) of one address (e-Series
flavours also on the read-only mirrors 30011, 30012, 30013:
:data:`READ_ONLY_PORTS`, which get exactly the same streams) and runs a single
``selectors`` loop in its own thread.  Every socket is non-blocking, so a
client that never reads, sends garbage or vanishes mid-message cannot stall
anything else.  It owns no robot logic: the :class:`MockController` (its
``handler``) supplies the bytes to stream and consumes what arrives.

Timing (the loop's timers are absolute, so the period does not drift):

- the RobotState stream on 30001/30002 (and 30011/30012) every 0.1 s,
  encoded once per tick and shared by all clients; a new client gets the
  greeting and a (full) RobotState right after ``accept``;
- the real-time packet every ``firmware.rt_period`` (0.008 s or 0.002 s)
  while a client is connected to 30003 or 30013; a late loop catches up (at most 10
  packets), so the packet Time advances by exactly one period per packet;
- per-client streams (RTDE): a client whose ``stream_period`` is set gets
  ``handler.client_stream(client)`` on its own absolute grid from
  ``next_stream``; a late loop sends one package and skips the missed grid
  points (an RTDE controller sends the newest, never a burst);
- a housekeeping tick every 0.05 s (power sequence, armed faults).

``silent`` stops every stream; ``muted`` (a set of ports) stops the streams
of those ports only (replies to requests still go out).

Write faults: ``fragment`` splits every message into chunks of that many
bytes, each sent with its own ``send`` call (TCP_NODELAY is set);
``slow_delay`` additionally holds each chunk that long after the previous
one of the same client, on a fixed grid (a late wakeup sends every chunk
already due, so a busy machine does not slow the write rate).  A client whose unsent backlog exceeds
:data:`MAX_BACKLOG` bytes skips whole stream messages (never part of one)
until it catches up; dashboard replies are never skipped.

Closing: dropped connections and :meth:`Server.stop` reset the TCP
connection (``SO_LINGER`` 0), so clients see ``ConnectionResetError``
rather than an EOF (urx 0.11.0 busy-loops forever on EOF).  A client that
reset its connection is read to the end before it is dropped, as a
controller's reader would: the bytes it sent last (a ``stopj`` just before
it exited) still count.
"""

from __future__ import annotations

import errno
import ipaddress
import queue
import selectors
import socket
import struct
import threading
import time
from collections import deque

PRIMARY, SECONDARY, REALTIME, DASHBOARD = 30001, 30002, 30003, 29999
RTDE = 30004
PORTS = (PRIMARY, SECONDARY, REALTIME, DASHBOARD, RTDE)
#: e-Series read-only mirrors of 30001, 30002, 30003 (UR "Remote Control Via TCP/IP")
PRIMARY_RO, SECONDARY_RO, REALTIME_RO = 30011, 30012, 30013
READ_ONLY_PORTS = (PRIMARY_RO, SECONDARY_RO, REALTIME_RO)
#: ports that carry the primary port's robot messages, the RobotState stream, the RT packets
PRIMARY_PORTS = (PRIMARY, PRIMARY_RO)
STATE_PORTS = (PRIMARY, SECONDARY, PRIMARY_RO, SECONDARY_RO)
RT_PORTS = (REALTIME, REALTIME_RO)
STATE_PERIOD = 0.1
HOUSEKEEPING_PERIOD = 0.05
MAX_BACKLOG = 256 * 1024
MAX_LINE = 64 * 1024


def is_loopback(host: str) -> bool:
    """True for a loopback address (127.0.0.0/8, ::1) or ``localhost``.

    >>> is_loopback("127.3.4.5"), is_loopback("0.0.0.0"), is_loopback("localhost")
    (True, False, True)
    """
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def free_loopback_address(rng=None, attempts: int = 200) -> str:
    """A random 127.x.y.z (x, y, z ≥ 2) where all the mock's ports are free now.

    The port check binds and closes each port, so a race with another
    process is possible but unlikely (16 million addresses).
    """
    import random

    rng = rng or random.SystemRandom()
    for _ in range(attempts):
        host = f"127.{rng.randint(2, 254)}.{rng.randint(2, 254)}.{rng.randint(2, 254)}"
        if ports_free(host):
            return host
    raise OSError("could not find a free loopback address for the mock controller")


def ports_free(host: str, ports=PORTS) -> bool:
    """True when every one of ``ports`` can be bound on ``host`` right now."""
    socks = []
    try:
        for port in ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            socks.append(s)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


class Client:
    """One accepted connection (owned by the I/O thread)."""

    _ids = 0

    def __init__(self, sock: socket.socket, port: int, peer):
        Client._ids += 1
        self.id = Client._ids
        self.sock = sock
        self.port = port
        self.peer = peer
        self.out: deque = deque()      # [not_before, bytes, droppable]
        self.backlog = 0
        self.closing = False           # close once the output is flushed
        self.last_chunk_at = 0.0
        self.blocked = False           # the socket buffer is full; wait for EVENT_WRITE
        self.inbuf = b""               # dashboard line buffer
        self.framer = None             # URScript framer (ports 30001-30003)
        self.rtde = None               # RTDE session (port 30004)
        self.stream_period = None      # s between packages of a per-client stream, None: no stream
        self.next_stream = 0.0         # monotonic due time of its next package
        self.connected_at = time.monotonic()
        #: how the connection ended: "eof" (the client closed politely), "reset" (it reset the connection or
        #: vanished), "dropped" (the mock dropped it), "closed" (the mock closed it after its output)
        self.ended = None

    def __repr__(self):
        return f"<Client {self.id} port {self.port} from {self.peer[0]}:{self.peer[1]}>"


class Server:
    """The I/O thread: listeners, clients, stream timers, write faults."""

    def __init__(self, host: str, handler, rt_period: float = 0.008, ports=PORTS):
        self.host = host
        self.handler = handler
        self.rt_period = rt_period
        self.ports = tuple(ports)
        self.clients: dict[int, Client] = {}
        self.fragment = 0
        self.slow_delay = 0.0
        self.silent = False           # freeze: send nothing on the streams
        self.muted: set = set()       # ports whose streams are held (freeze of some streams only)
        self._sel = None
        self._listeners: dict[int, socket.socket] = {}
        self._calls: queue.SimpleQueue = queue.SimpleQueue()
        self._wake_r = self._wake_w = None
        self._thread = None
        self._stopping = False
        self.started = threading.Event()
        self.error = None

    # -- life cycle ---------------------------------------------------------
    def start(self):
        """Bind all ports (raising OSError if one is taken) and start the I/O thread."""
        self._sel = selectors.DefaultSelector()
        try:
            for port in self.ports:
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._listeners[port] = s
                s.bind((self.host, port))
                s.listen(32)
                s.setblocking(False)
                self._sel.register(s, selectors.EVENT_READ, ("listen", port))
        except OSError:
            self._close_all()
            raise
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, ("wake", None))
        self._thread = threading.Thread(target=self._run, name=f"ur3dq-mock-io-{self.host}", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 1.0):
        """Stop the loop, reset every connection, close every socket; join the thread."""
        self._stopping = True
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout)
            alive = self._thread.is_alive()
            self._thread = None
            if alive:  # pragma: no cover - defensive
                raise RuntimeError("mock controller I/O thread did not stop in time")
        else:
            self._close_all()

    # -- thread-safe entry points ----------------------------------------------
    def call(self, fn, *args):
        """Run ``fn(*args)`` on the I/O thread (soon)."""
        self._calls.put((fn, args))
        self._wake()

    def send(self, client_id: int, data: bytes, droppable: bool = False):
        self.call(self._queue_to, client_id, data, droppable)

    def broadcast(self, ports, data: bytes, droppable: bool = False):
        """Queue ``data`` for every client on ``ports``."""
        self.call(self._broadcast, tuple(ports), data, droppable)

    def drop(self, ports=None):
        """Reset every connection on ``ports`` (all ports when None)."""
        self.call(self._drop, None if ports is None else tuple(ports))

    def stream_muted(self, port) -> bool:
        """True when the streams of ``port`` are held (``silent`` or ``muted``)."""
        return self.silent or port in self.muted

    def client_count(self, port=None) -> int:
        return sum(1 for c in list(self.clients.values()) if port is None or c.port == port)

    # -- loop -----------------------------------------------------------
    def _wake(self):
        w = self._wake_w
        if w is not None:
            try:
                w.send(b"x")
            except (BlockingIOError, OSError):
                pass

    def _run(self):
        now = time.monotonic()
        next_state = now + STATE_PERIOD
        next_house = now
        next_rt = now
        try:
            self.started.set()
            while not self._stopping:
                now = time.monotonic()
                deadlines = [next_state, next_house]
                has_rt = any(c.port in RT_PORTS for c in self.clients.values())
                if has_rt:
                    deadlines.append(next_rt)
                deadlines.extend(c.next_stream for c in self.clients.values() if c.stream_period)
                deadlines.extend(self._pending_chunk_times())
                timeout = max(0.0, min(deadlines) - now)
                for key, mask in self._sel.select(timeout):
                    kind, arg = key.data
                    if kind == "listen":
                        self._accept(arg)
                    elif kind == "wake":
                        try:
                            while self._wake_r.recv(4096):
                                pass
                        except (BlockingIOError, OSError):
                            pass
                    else:
                        client = arg
                        if mask & selectors.EVENT_READ:
                            self._read(client)
                        if mask & selectors.EVENT_WRITE and client.id in self.clients:
                            self._flush(client)
                self._run_calls()
                now = time.monotonic()
                if now >= next_house:
                    self._safe(self.handler.housekeeping, now)
                    next_house = max(next_house + HOUSEKEEPING_PERIOD, now)
                if now >= next_state:
                    next_state += STATE_PERIOD
                    if next_state < now:          # badly late: restart the grid
                        next_state = now + STATE_PERIOD
                    ports = tuple(p for p in STATE_PORTS if not self.stream_muted(p))
                    if ports:
                        msg = self._safe(self.handler.state_message)
                        if msg:
                            self._broadcast(ports, msg, True)
                if has_rt:
                    if now >= next_rt:
                        late = int((now - next_rt) / self.rt_period) + 1
                        if late > 10:
                            next_rt = now
                            late = 1
                        if not self.stream_muted(REALTIME):
                            for _ in range(late):
                                pkt = self._safe(self.handler.rt_message)
                                if pkt:
                                    self._broadcast(RT_PORTS, pkt, True)
                        next_rt += late * self.rt_period
                else:
                    next_rt = now
                for client in list(self.clients.values()):
                    if client.stream_period:
                        self._stream_client(client, now)
                for client in list(self.clients.values()):
                    if client.out and not client.blocked:
                        self._flush(client)
        except Exception as exc:  # pragma: no cover - reported, not swallowed
            self.error = exc
            raise
        finally:
            self._close_all()

    def _stream_client(self, client: Client, now: float):
        """Queue the client's stream package when due; a late loop skips the missed grid points."""
        if now < client.next_stream:
            return
        period = client.stream_period
        missed = int((now - client.next_stream) / period)
        client.next_stream += (missed + 1) * period
        if self.stream_muted(client.port):
            return
        pkt = self._safe(self.handler.client_stream, client)
        if pkt:
            self._queue(client, pkt, True)

    def _safe(self, fn, *args):
        try:
            return fn(*args)
        except Exception as exc:  # a bug in the handler must not kill the streams
            self.error = exc
            import traceback

            traceback.print_exc()
            return None

    def _run_calls(self):
        while True:
            try:
                fn, args = self._calls.get_nowait()
            except queue.Empty:
                return
            self._safe(fn, *args)

    def _pending_chunk_times(self):
        if not self.slow_delay:
            return []
        return [c.out[0][0] for c in self.clients.values() if c.out and not c.blocked]

    # -- connections --------------------------------------------------------
    def _accept(self, port):
        listener = self._listeners[port]
        while True:
            try:
                sock, peer = listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            sock.setblocking(False)
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:
                pass
            client = Client(sock, port, peer)
            self.clients[client.id] = client
            self._sel.register(sock, selectors.EVENT_READ, ("client", client))
            greeting = self._safe(self.handler.on_connect, client)
            for data in greeting or ():
                self._queue(client, data, False)

    def _read(self, client: Client):
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            client.ended = "reset"
            self._close(client, reset=True)
            return
        if not data:
            client.ended = "eof"
            self._close(client, reset=False)
            return
        self._safe(self.handler.on_data, client, data)

    def _read_remaining(self, client: Client):
        """Hand everything still queued on a dying connection to the handler (a reset keeps it readable)."""
        while client.id in self.clients:
            try:
                data = client.sock.recv(65536)
            except OSError:
                return
            if not data:
                return
            self._safe(self.handler.on_data, client, data)

    def _close(self, client: Client, reset: bool):
        if self.clients.pop(client.id, None) is None:
            return
        if client.ended is None:
            client.ended = "dropped" if reset else "closed"
        try:
            self._sel.unregister(client.sock)
        except (KeyError, ValueError, OSError):
            pass
        if reset:
            try:
                client.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            except OSError:
                pass
        try:
            client.sock.close()
        except OSError:
            pass
        self._safe(self.handler.on_disconnect, client)

    def _drop(self, ports):
        for client in list(self.clients.values()):
            if ports is None or client.port in ports:
                self._close(client, reset=True)

    def _close_all(self):
        for client in list(self.clients.values()):
            self._close(client, reset=True)
        for s in self._listeners.values():
            try:
                s.close()
            except OSError:
                pass
        self._listeners.clear()
        for s in (self._wake_r, self._wake_w):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        self._wake_r = self._wake_w = None
        if self._sel is not None:
            try:
                self._sel.close()
            except Exception:
                pass

    # -- output ---------------------------------------------------------------
    def _broadcast(self, ports, data, droppable):
        for client in list(self.clients.values()):
            if client.port in ports:
                self._queue(client, data, droppable)

    def _queue_to(self, client_id, data, droppable):
        client = self.clients.get(client_id)
        if client is not None:
            self._queue(client, data, droppable)

    def _queue(self, client: Client, data: bytes, droppable: bool):
        if client.closing or not data:
            return
        if droppable and client.backlog > MAX_BACKLOG:
            return
        if self.fragment > 0:
            n = self.fragment
            chunks = [data[i:i + n] for i in range(0, len(data), n)]
        elif self.slow_delay:
            chunks = [data[i:i + 100] for i in range(0, len(data), 100)]
        else:
            chunks = [data]
        queued_at = time.monotonic()
        for chunk in chunks:
            # [not_before (0: not yet due-dated), memoryview, whole-chunk flag, time queued]
            client.out.append([0.0, memoryview(chunk), droppable, queued_at])
            client.backlog += len(chunk)

    def reset_client(self, client_id: int):
        """Reset one connection (``SO_LINGER`` 0) on the I/O thread, dropping its unsent output."""
        def reset():
            client = self.clients.get(client_id)
            if client is not None:
                self._close(client, reset=True)
        self.call(reset)

    def close_after_flush(self, client_id: int):
        def mark():
            client = self.clients.get(client_id)
            if client is not None:
                client.closing = True
                if not client.out:
                    self._close(client, reset=False)
        self.call(mark)

    def _flush(self, client: Client):
        now = time.monotonic()
        while client.out:
            entry = client.out[0]
            if self.slow_delay:
                if entry[0] == 0.0:
                    # due on the client's fixed grid: a late wakeup sends every piece already due (each its
                    # own send), so a busy machine's wakeup jitter does not slow the write rate down
                    entry[0] = max(entry[3], client.last_chunk_at + self.slow_delay)
                if entry[0] > now:
                    break
            view = entry[1]
            try:
                sent = client.sock.send(view)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except OSError as exc:
                if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    sent = 0
                else:
                    # the client is gone (reset); what it sent before is still readable, and a controller,
                    # which reads each connection apart from writing it, acts on it (a last stopj)
                    client.ended = "reset"
                    self._read_remaining(client)
                    self._close(client, reset=True)
                    return
            client.backlog -= sent
            if sent < len(view):
                entry[1] = view[sent:]
                client.blocked = True
                self._want_write(client, True)
                return
            client.blocked = False
            client.out.popleft()
            client.last_chunk_at = entry[0] if self.slow_delay and entry[0] else now
        self._want_write(client, False)
        if not client.out and client.closing:
            self._close(client, reset=False)

    def _want_write(self, client: Client, on: bool):
        if client.id not in self.clients:
            return
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if on else 0)
        try:
            if self._sel.get_key(client.sock).events != events:
                self._sel.modify(client.sock, events, ("client", client))
        except (KeyError, ValueError, OSError):
            pass
