"""The live view: the journal's Foxglove channels (service/foxglove_view.py), streamed to the
Foxglove app over its WebSocket protocol with foxglove-sdk's server (`cascade serve --foxglove`).

The server has a context of its own, so nothing else logged through foxglove-sdk in the process
reaches it. Channels are advertised as the first message of each is logged, which no client has
subscribed to yet; so each channel's last message is sent again whenever a client subscribes to
it (the robot's URDF, logged once a goal, reaches a client that joins mid-goal). The server binds
to 127.0.0.1 unless `log.foxglove_host` says otherwise: it has no authentication.
"""

import threading

import foxglove
from foxglove.websocket import ServerListener

from skills.errors import SkillError


class LiveViewUnavailable(SkillError):
    """The Foxglove WebSocket server cannot start (e.g. the port is taken)."""

    code = "LiveViewUnavailable"


class LiveView:
    def __init__(self, host: str, port: int, name: str = "skill-cascade"):
        self._context = foxglove.Context()
        self._lock = threading.Lock()
        self._last: dict[int, tuple[foxglove.Channel, bytes, int]] = {}   # channel id -> its last message
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context,
                                                 server_listener=_Latch(self))
        except (RuntimeError, OSError) as e:    # the Rust core's failures (a taken port) are RuntimeErrors
            raise LiveViewUnavailable(f"cannot serve the Foxglove live view on {host}:{port}: {e}; "
                                      f"pick another port with --foxglove PORT (0: any free one)") from None
        self.host = host
        self._channels: dict[tuple[str, str], foxglove.Channel] = {}

    @property
    def port(self) -> int:
        return self._server.port

    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def log(self, topic: str, schema, message_encoding: str, payload: bytes, log_time_ns: int) -> None:
        """One message on `topic`; `schema` has .name, .encoding, .data (a foxglove.Schema or alike)."""
        channel = self._channels.get((topic, schema.name))
        if channel is None:
            channel = foxglove.Channel(topic, schema=foxglove.Schema(name=schema.name, encoding=schema.encoding,
                                                                     data=bytes(schema.data)),
                                       message_encoding=message_encoding, context=self._context)
            self._channels[(topic, schema.name)] = channel
        with self._lock:
            self._last[channel.id()] = (channel, payload, log_time_ns)
        channel.log(payload, log_time=log_time_ns)

    def resend(self, channel_id: int) -> None:
        """The channel's last message again (every subscriber gets it: a repeated frame is harmless)."""
        with self._lock:
            last = self._last.get(channel_id)
        if last is not None:
            channel, payload, log_time_ns = last
            channel.log(payload, log_time=log_time_ns)

    def close(self) -> None:
        self._server.stop()


class _Latch(ServerListener):
    def __init__(self, live: LiveView):
        self.live = live

    def on_subscribe(self, client, channel) -> None:
        self.live.resend(channel.id)
