"""The live view: a flight's log messages served over the Foxglove WebSocket protocol as it flies.

:class:`LiveServer` is a `harness.logs.writer.FlightLogWriter` mirror: every message the writer
puts in the MCAP log goes out unchanged on a channel of the same topic, with the same schema
(``ros2msg`` text of the ROS 2 type, :func:`harness.logs.schema.msgdef`) and encoding (``cdr``),
stamped with the same simulation time. A Foxglove layout made for the log therefore opens the live
flight, and a client sees exactly what the log will hold. The server is the ``foxglove-sdk``
package's (``foxglove.start_server``) on its own ``foxglove.Context``, so two servers in one process
do not share channels.

Every topic of :data:`harness.logs.schema.TOPIC_TYPES` that the flight writes is advertised from
the start (``topics``), also those whose first message comes late (an accepted window's image):
a client may subscribe before the first one.
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Iterable

from harness.logs.schema import TOPIC_TYPES, LogError, Topic, msgdef

log = logging.getLogger(__name__)

LIVE_PORT_BASE = 8765
"""Foxglove WebSocket port of instance 0 (Foxglove's default ``ws://localhost:8765``); instance i: +i."""


class LiveServerError(LogError):
    """The live view cannot start (its TCP port is taken)."""


def tcp_port_free(port: int, host: str = "127.0.0.1") -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind((host, port))
        except OSError:
            return False
    return True


class LiveServer:
    """A Foxglove WebSocket server mirroring a flight log (see the module docstring).

    Parameters
    ----------
    port : TCP port (``LIVE_PORT_BASE + instance``).
    topics : the topics to advertise from the start (default: all of ``TOPIC_TYPES``).
    host : address to listen on (``127.0.0.1``; ``0.0.0.0`` to serve another machine).
    name : the server's name as Foxglove shows it.
    """

    def __init__(self, port: int, topics: Iterable[Topic] | None = None, host: str = "127.0.0.1",
                 name: str = "uavsar") -> None:
        import foxglove

        if not tcp_port_free(port, host):
            raise LiveServerError(f"live view: TCP port {port} on {host} is busy (another flight's live view?); "
                                  "pick another --instance")
        self.port, self.host = int(port), host
        self._foxglove = foxglove
        self._context = foxglove.Context()
        self._channels: dict[str, object] = {}
        self.n_published = 0
        for topic in (topics if topics is not None else TOPIC_TYPES):
            self._channel(Topic(topic).value, TOPIC_TYPES[Topic(topic)].value)
        self._server = foxglove.start_server(name=name, host=host, port=self.port, context=self._context)

    @property
    def url(self) -> str:
        return f"ws://{'localhost' if self.host in ('127.0.0.1', '0.0.0.0') else self.host}:{self.port}"

    def _channel(self, topic: str, msgtype: str):
        ch = self._channels.get(topic)
        if ch is None:
            schema = self._foxglove.Schema(name=msgtype, encoding="ros2msg", data=msgdef(msgtype).encode())
            ch = self._foxglove.Channel(topic, schema=schema, message_encoding="cdr", context=self._context)
            self._channels[topic] = ch
        return ch

    def publish(self, topic: str, msgtype: str, t_ns: int, data: bytes) -> None:
        """One CDR message on ``topic`` at simulation time ``t_ns`` (the log's ``log_time``)."""
        self._channel(topic, msgtype).log(bytes(data), log_time=int(t_ns))
        self.n_published += 1

    def close(self) -> None:
        """Stop the server (clients are disconnected); idempotent."""
        if self._server is not None:
            try:
                self._server.stop()
            except Exception:  # stopping must not hide the flight's own result
                log.exception("live view: stopping the server")
            self._server = None
        for ch in self._channels.values():
            ch.close()
        self._channels.clear()
