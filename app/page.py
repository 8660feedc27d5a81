"""What every lab page has, live or replayed: the viser server on a checked port, classroom mode (who
may move the controls, how many pages), the gate every control sits behind (app/gate.py) and the
view buttons. LabServer (app/server.py) and ReplayServer (app/replay.py) build their GUIs on it.
"""
from __future__ import annotations

import asyncio
import errno
import logging
import socket

import viser

from mixerlab.lab import Classroom, ConfigError

from .gate import ClientGate

DEFAULT_PORT = 8080
log = logging.getLogger(__name__)


def _in_use(host: str, port: int) -> ConfigError:
    return ConfigError(f"port {port} on {host} is in use: choose another port, or give none to take the next "
                       f"free one from {DEFAULT_PORT}")


def _check_port(host: str, port: int) -> None:
    """Refuse (ConfigError) a port outside 1..65535, or one that cannot be listened on now."""
    if not (isinstance(port, int) and 1 <= port <= 65535):
        raise ConfigError(f"port {port!r}: must be a whole number in 1..65535")
    try:
        family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][0]
        socket.create_server((host, port), family=family).close()  # SO_REUSEADDR, as viser's server
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise _in_use(host, port) from None
        raise ConfigError(f"cannot listen on {host} port {port}: {exc.strerror or exc}") from None


class Page:
    """A viser server for one lab page. host defaults to 127.0.0.1 (this machine only); port None is
    8080 or the next free port after it, a port given must be free (else ConfigError). classroom:
    the teacher token and the room's limits (lab.classroom); without a token every client moves the
    controls, with one only the teacher's page does. Subclasses build their GUI, then `_wire` each
    control, and define `view_box`."""

    def __init__(self, host: str = "127.0.0.1", port: int | None = None, verbose: bool = False,
                 classroom: Classroom | None = None):
        if port is not None:
            _check_port(host, port)
        self.server = viser.ViserServer(host=host, port=DEFAULT_PORT if port is None else port, verbose=verbose)
        if port is not None and self.server.get_port() != port:  # taken since _check_port: viser moved on
            self.server.stop()
            raise _in_use(host, port)
        self.server.scene.set_up_direction("+z")
        # nothing here casts a shadow, yet the default lights would draw shadow maps every frame, a cost
        # a software-rendered page (a school laptop without WebGL on its GPU) pays in frame rate
        self.server.scene.configure_default_lights(cast_shadow=False)
        self.classroom = classroom or Classroom()
        self.gate = ClientGate(self.server, may_control=self.is_teacher)
        self.server.on_client_connect(self._admit)

    def _connection(self, client_id: int):
        return self.server._websock_server._live_connections.get(client_id)  # viser 1.1 (pinned <1.2)

    def is_teacher(self, client_id: int) -> bool:
        """Whether a client may move the controls: every client without a token, else the one whose
        websocket path carries it."""
        connection = self._connection(client_id)
        return self.classroom.is_teacher_path(connection.request.path if connection is not None else None)

    def _admit(self, client) -> None:
        """Close the connection of a client past classroom.max_clients."""
        if len(self.server.get_clients()) <= self.classroom.max_clients:
            return
        connection = self._connection(client.client_id)
        log.warning("refused client %s: the lab has its %s clients", client.client_id, self.classroom.max_clients)
        if connection is not None:
            asyncio.run_coroutine_threadsafe(
                connection.close(1008, f"the lab is full ({self.classroom.max_clients} pages)"), self.server._event_loop)

    @property
    def url(self) -> str:
        host = self.server.get_host()
        shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
        return f"http://{shown}:{self.server.get_port()}"

    def _classroom_note(self) -> None:
        if self.classroom.token is not None:
            self.server.gui.add_markdown("**Classroom:** the teacher's page moves the controls. Yours shows the "
                                         "same mixer: orbit it with the mouse, or use the view buttons.")

    def _wire(self, handle, name: str, check, act, camera: bool = False) -> None:
        """Put handle behind the gate with check (a sent value's rule) and call act(value) with each
        value a client sent that passed it and changed it (not on a value the server set; see app.gate).
        act may still refuse (the state changed since the gate looked): then that client is told."""
        self.gate.add(name, handle, check, public=camera, act=act)

    def _view_buttons(self) -> None:
        """Top and side view buttons: each moves only the camera of the page that clicked it."""
        gui = self.server.gui
        with gui.add_folder("View"):
            self.top_btn = gui.add_button("Top view")
            self.side_btn = gui.add_button("Side view")
        self._wire(self.top_btn, "Top view", None, None, camera=True)
        self._wire(self.side_btn, "Side view", None, None, camera=True)
        self.top_btn.on_click(lambda event: self._camera(event.client, top=True))
        self.side_btn.on_click(lambda event: self._camera(event.client, top=False))

    def view_box(self) -> tuple[float, float, float]:
        """(centre x, half width, height) [m] of what the page shows."""
        raise NotImplementedError

    def _set_initial_camera(self) -> None:
        cx, half, height = self.view_box()
        self.server.initial_camera.position = (cx + 1.6 * half, -2.2 * half, 1.6 * height)
        self.server.initial_camera.look_at = (cx, 0.0, 0.15 * height)
        self.server.initial_camera.near = 0.02 * half

    def _camera(self, client, top: bool) -> None:
        if client is None:
            return
        cx, half, height = self.view_box()
        with client.atomic():
            if top:
                client.camera.up_direction = (0.0, 1.0, 0.0)
                client.camera.position = (cx, 0.0, 0.3 * height + 2.2 * half)
                client.camera.look_at = (cx, 0.0, 0.0)
            else:
                client.camera.up_direction = (0.0, 0.0, 1.0)
                client.camera.position = (cx, -2.6 * half, 0.3 * height)
                client.camera.look_at = (cx, 0.0, 0.2 * height)

    def close(self) -> None:
        """Stop the web server and the gate's thread."""
        self.server.stop()
        self.gate.close()
