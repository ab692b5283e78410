"""The live view: the journal's Foxglove channels (service/foxglove_view.py), streamed to the
Foxglove app over its WebSocket protocol with foxglove-sdk's server (`cascade serve --foxglove`).

The server has a context of its own, so nothing else logged through foxglove-sdk in the process
reaches it. Channels are advertised as the first message of each is logged. The server binds to
127.0.0.1 unless `log.foxglove_host` says otherwise: it has no authentication.
"""

import foxglove

from skills.errors import SkillError


class LiveViewUnavailable(SkillError):
    """The Foxglove WebSocket server cannot start (e.g. the port is taken)."""

    code = "LiveViewUnavailable"


class LiveView:
    def __init__(self, host: str, port: int, name: str = "skill-cascade"):
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context)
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
        channel.log(payload, log_time=log_time_ns)

    def close(self) -> None:
        self._server.stop()
