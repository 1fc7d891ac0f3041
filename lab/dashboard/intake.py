"""What a browser may send the server, checked before viser acts on it.

viser casts a GUI value to its handle's type before any callback runs (``bool("false")`` is
True, ``float("x")`` raises in its handler, a dropdown takes any string) and keeps every part
of an upload in memory until the whole file is there. The two guards below sit in front of
viser's own handlers on one client's connection: a value of the wrong type or choice is
dropped and shown to that student (never logged whole), and an upload is refused from its
declared size and part count, and again as soon as its parts add up to more than declared,
so a client never makes the server hold more than these limits.
"""

from __future__ import annotations

from collections.abc import Callable

import viser
from viser import _messages as messages

from lab.dashboard.settings import shown

MAX_UPLOAD_BYTES = 20_000_000  #: one upload (and one file) [bytes]
MAX_UPLOADS_IN_FLIGHT = 2  #: unfinished uploads a session may hold at once
MAX_SESSION_UPLOAD_BYTES = MAX_UPLOADS_IN_FLIGHT * MAX_UPLOAD_BYTES  #: declared bytes in flight per session
MAX_NAME_CHARS = 255  #: an upload's file name


def _first_to_run(client: viser.ClientHandle, message_cls, handler) -> None:
    """Register ``handler`` on this client's connection, ahead of viser's own handlers."""
    iface = client.gui._websock_interface
    iface.register_handler(message_cls, handler)
    handlers = iface._incoming_handlers[message_cls]
    handlers.insert(0, handlers.pop())


def guard_values(client: viser.ClientHandle, refuse: Callable[[str], None]) -> None:
    """Check every GUI value this client sends against its handle's type (and a dropdown's
    options) before viser casts it; ``refuse(message)`` is called for a value dropped.

    A checkbox takes a bool or ``"true"`` / ``"false"``; a number input an int or a float (ranges
    are the settings' business); a dropdown one of its options. Properties other
    than ``value`` are not the page's to change and are dropped.
    """
    handles = client.gui._gui_input_handle_from_uuid

    def check(client_id, message: messages.GuiUpdateMessage) -> None:
        handle = handles.get(message.uuid)
        updates = message.updates if isinstance(message.updates, dict) else {}
        message.updates = {}
        if handle is None or "value" not in updates:
            return
        value, current = updates["value"], handle._impl.value
        label = getattr(handle, "label", "a control")
        if isinstance(current, bool):
            if isinstance(value, str) and value.lower() in ("true", "false"):
                value = value.lower() == "true"
            ok = isinstance(value, bool)
        elif isinstance(current, (int, float)):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)  # the range: the settings' check
        elif isinstance(current, str):
            ok = isinstance(value, str) and value in getattr(handle, "options", (value,))
        else:
            ok = False  # tuples, files: nothing on this page takes them from a GuiUpdateMessage
        if ok:
            message.updates = {"value": value}
        else:
            refuse(f"{label}: {shown(value)} is not a value of this control")

    _first_to_run(client, messages.GuiUpdateMessage, check)


def guard_uploads(client: viser.ClientHandle, refuse: Callable[[str], None]) -> None:
    """Refuse an upload before viser buffers it: from the sizes it declares, then part by part."""
    states = client.gui._current_file_upload_states

    def in_flight() -> tuple[int, int]:
        mine = [s for s in list(states.values()) if s["client_id"] == client.client_id]
        return len(mine), sum(int(s["total_bytes"]) for s in mine)

    def start(client_id, message: messages.FileTransferStartUpload) -> None:
        size, parts = message.size_bytes, message.part_count
        n, declared = in_flight()
        name = shown(message.filename)
        why = None
        if not (isinstance(message.filename, str) and len(message.filename) <= MAX_NAME_CHARS):
            why = f"{name}: a file name of at most {MAX_NAME_CHARS} characters"
        elif not (isinstance(size, int) and isinstance(parts, int) and 0 <= parts <= max(size, 0) + 1 and size >= 0):
            why = f"{name}: the upload declares {shown(size)} bytes in {shown(parts)} parts"
        elif size > MAX_UPLOAD_BYTES:
            why = f"{name}: {size / 1e6:.1f} MB is over the {MAX_UPLOAD_BYTES / 1e6:.0f} MB limit"
        elif n >= MAX_UPLOADS_IN_FLIGHT or declared + size > MAX_SESSION_UPLOAD_BYTES:
            why = f"{name}: wait for your other uploads to finish (at most {MAX_UPLOADS_IN_FLIGHT} at once)"
        if why is not None:
            message.source_component_uuid = ""  # viser then ignores the transfer and its parts
            refuse(why)

    def part(client_id, message: messages.FileTransferPart) -> None:
        state = states.get(message.transfer_uuid)
        if state is None:
            return
        content = message.content
        if not isinstance(content, bytes) or state["transferred_bytes"] + len(content) > state["total_bytes"]:
            states.pop(message.transfer_uuid, None)
            message.transfer_uuid = ""
            refuse(f"{shown(state['filename'])}: the upload sent more than the {state['total_bytes']} bytes it declared")

    _first_to_run(client, messages.FileTransferStartUpload, start)
    _first_to_run(client, messages.FileTransferPart, part)
