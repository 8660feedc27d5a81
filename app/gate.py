"""The server's gate in front of viser's handlers of client messages: no value from a browser is trusted.

viser applies a client's GUI update to the shared GUI state (any property, cast to the property's
type: "nan" becomes NaN), broadcasts it to every other client and only then calls the lab's
callbacks. So the lab checks each message before viser sees it:

- a GUI update must name one of the lab's controls, change its `value` and nothing else, come from a
  client that may control the lab (`may_control`), within `max_messages_per_s`, and pass that
  control's check (lab.controls: the rules of a preset key, with one-line messages);
- every other message type that viser would act on (uploads, forms, share-URL requests, which would
  open a public tunnel, commands) is dropped: the lab uses none of them. The camera, which is each
  client's own, is not gated.

A refusal is told to that client only (a notification with the one-line message), and that client's
control is set back to the server's value; nothing is applied and nothing is broadcast.

A control's act gets the value its client sent (cast as viser casts it), not the control's value when
the act runs: the server may have set that since (the replay's time slider follows its clock). Acts
run one at a time, in the order their messages came, on a thread of the gate's.
"""
from __future__ import annotations

import inspect
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import viser
from viser import _messages

log = logging.getLogger(__name__)

Check = Callable[[object], None]
Act = Callable[[object], None]


@dataclass(frozen=True)
class Control:
    """A lab control: its name (for messages), its viser handle, the check of a sent value (raises
    ValueError with one line; buttons have no value to check) and the act that applies a sent value
    that passed (may raise ValueError too: the state changed since the check)."""

    name: str
    handle: object
    check: Check | None = None
    public: bool = False  # any client may use it (a view button: it moves only that client's camera)
    act: Act | None = None


class RateLimit:
    """At most `per_s` messages a second for each client, with a burst of as many (a token bucket)."""

    def __init__(self, per_s: float):
        self.per_s = float(per_s)
        self._tokens: dict[int, tuple[float, float]] = {}
        self._lock = threading.Lock()

    def take(self, client_id: int) -> bool:
        now = time.monotonic()
        with self._lock:
            tokens, last = self._tokens.get(client_id, (self.per_s, now))
            tokens = min(self.per_s, tokens + (now - last) * self.per_s)
            ok = tokens >= 1.0
            self._tokens[client_id] = (tokens - 1.0 if ok else tokens, now)
        return ok

    def forget(self, client_id: int) -> None:
        with self._lock:
            self._tokens.pop(client_id, None)


class ClientGate:
    """Installed on a ViserServer once its GUI exists; `controls` maps viser uuids to Controls."""

    def __init__(self, server: viser.ViserServer, may_control: Callable[[int], bool],
                 max_messages_per_s: float = 20.0):
        self.server = server
        self.may_control = may_control
        self.controls: dict[str, Control] = {}
        self.limit = RateLimit(max_messages_per_s)
        self.refused: list[tuple[int, str]] = []  # (client id, message), the last 100: tests and logs read it
        self._told: dict[int, float] = {}  # when each client was last shown a refusal (at most one a second)
        self._acts = ThreadPoolExecutor(1, thread_name_prefix="mixerlab-gate")  # in the order sent
        handlers = server._websock_server._incoming_handlers  # viser 1.1's dispatch table (pinned <1.2)
        self._gui_handlers = list(handlers.get(_messages.GuiUpdateMessage, []))
        for message_type in list(handlers):
            handlers[message_type] = [self._on_gui_update if message_type is _messages.GuiUpdateMessage
                                      else self._drop]
        server.on_client_disconnect(lambda client: (self.limit.forget(client.client_id),
                                                    self._told.pop(client.client_id, None)))

    def add(self, name: str, handle, check: Check | None = None, public: bool = False, act: Act | None = None) -> None:
        self.controls[handle._impl.uuid] = Control(name, handle, check, public, act)

    def verdict(self, client_id: int, message: _messages.GuiUpdateMessage) -> str | None:
        """None if the update may go to viser, else why not (one line)."""
        control = self.controls.get(message.uuid)
        if control is None:
            return f"no control {message.uuid!r} on this page"
        if not control.public and not self.may_control(client_id):
            return f"{control.name}: this page is read-only (only the teacher's page moves the controls)"
        if not self.limit.take(client_id):
            return f"{control.name}: over {self.limit.per_s:g} changes a second; wait a moment"
        if set(message.updates) != {"value"}:
            extra = sorted(set(message.updates) - {"value"}) or ["(none)"]
            return f"{control.name}: only its value may change, not {', '.join(map(str, extra))}"
        if control.check is not None:
            try:
                control.check(message.updates["value"])
            except ValueError as exc:
                return str(exc)
        return None

    async def _on_gui_update(self, client_id: int, message: _messages.GuiUpdateMessage) -> None:
        why = self.verdict(client_id, message)
        if why is not None:
            self.refuse(client_id, why, self.controls.get(message.uuid))
            return
        control = self.controls[message.uuid]
        state = control.handle._impl
        value = message.updates["value"] if state.is_button else type(state.value)(message.updates["value"])
        changed = state.is_button or value != state.value
        for handler in self._gui_handlers:
            done = handler(client_id, message)
            if inspect.isawaitable(done):
                await done
        if control.act is not None and changed:
            self._acts.submit(self._act, client_id, control, value)

    def _act(self, client_id: int, control: Control, value) -> None:
        try:
            control.act(value)
        except ValueError as exc:
            self.refuse(client_id, str(exc), control)
        except Exception:  # noqa: BLE001 - a failing act must not stop the ones after it
            log.exception("%s: applying %r failed", control.name, value)

    async def _drop(self, client_id: int, message) -> None:
        self.refuse(client_id, f"{type(message).__name__}: not used by this lab", None)

    def refuse(self, client_id: int, why: str, control: Control | None = None) -> None:
        """Tell one client why (at most once a second) and show it the server's value of control again."""
        log.info("refused client %s: %s", client_id, why)
        self.refused.append((client_id, why))
        del self.refused[:-100]
        client = self.server.get_clients().get(client_id)
        if client is None:
            return
        if control is not None and not control.handle._impl.is_button:
            client._websock_connection.queue_message(
                _messages.GuiUpdateMessage(control.handle._impl.uuid, {"value": control.handle.value}))
        now = time.monotonic()
        if now - self._told.get(client_id, -1.0) >= 1.0:
            self._told[client_id] = now
            client.add_notification("Refused", why, auto_close_seconds=6.0, color="red")

    def close(self) -> None:
        """Stop taking acts; one running finishes."""
        self._acts.shutdown(wait=False, cancel_futures=True)
