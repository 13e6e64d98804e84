"""Bounds on what a browser can send the designer over viser's wire: GUI updates and file uploads.

A browser's GUI input sends ``GuiUpdateMessage(updates={"value": v})`` and nothing else; viser 1.1
applies any property a client names (``disabled`` too) and any value (a dropdown's outside its
options). :func:`guard_gui_updates` keeps only a value, of an enabled input, that the input could
have produced: one of a dropdown's options, a string of at most :data:`MAX_TEXT` characters.

viser 1.1 buffers every part of an upload in memory until the last one arrives, whatever size the
client declares, for any upload button (a disabled one too), and several uploads of one client at
once. :func:`guard_uploads` puts a check in front of viser's two upload handlers:

* an upload is refused at its start when it declares more than ``max_bytes``, more parts than
  bytes, comes from a button that is disabled in that tab (a locked import), or while the same
  client has another upload in flight;
* a transfer is dropped as soon as its parts add up to more than it declared.

The client is told why in a notification. What reaches the panels is then at most ``max_bytes``.
"""

from __future__ import annotations

from typing import Any

import viser
from viser import _messages

MAX_TEXT = 10_000
"""The longest string a text input takes from a browser."""


def update_refusal(handle: Any, updates: dict[str, Any]) -> str | None:
    """Why a browser's update of the input ``handle`` is dropped, or None to let viser apply it."""
    if handle is None:
        return None  # viser ignores updates of unknown elements itself
    if set(updates) != {"value"}:
        return f"only a value can be set from the browser, not {sorted(updates)}"
    props = handle._impl.props
    if getattr(props, "disabled", False):
        return "the input is disabled"
    value = updates["value"]
    options = getattr(props, "options", None)
    if options is not None and isinstance(handle._impl.value, str) and value not in options:
        return "not one of the options"
    if isinstance(value, str) and len(value) > MAX_TEXT:
        return f"{len(value)} characters; at most {MAX_TEXT}"
    return None


def guard_gui_updates(client: viser.ClientHandle) -> None:
    """Put :func:`update_refusal` in front of viser's GUI-update handler of ``client``'s GUI."""
    gui: Any = client.gui
    interface: Any = client._websock_connection
    apply = gui._handle_gui_updates

    async def guarded(client_id: int, message: _messages.GuiUpdateMessage) -> None:
        handle = gui._gui_input_handle_from_uuid.get(message.uuid)
        if update_refusal(handle, dict(message.updates)) is None:
            await apply(client_id, message)

    interface.unregister_handler(_messages.GuiUpdateMessage, apply)
    interface.register_handler(_messages.GuiUpdateMessage, guarded)


def upload_refusal(message: _messages.FileTransferStartUpload, max_bytes: int, button: Any,
                   in_flight: int) -> str | None:
    """Why the upload ``message`` announces is refused, or None to let viser take it."""
    if button is None:
        return None  # viser ignores uploads to unknown buttons itself
    if button._impl.props.disabled:
        return "this upload button is locked in this tab"
    if message.size_bytes < 0 or message.size_bytes > max_bytes:
        return f"the file has {message.size_bytes} bytes; at most {max_bytes} (service limit)"
    if message.part_count < 0 or message.part_count > max(1, message.size_bytes):
        return f"an upload of {message.size_bytes} bytes cannot come in {message.part_count} parts"
    if in_flight > 0:
        return "another upload of this tab is still arriving: wait for it to finish"
    return None


def guard_uploads(client: viser.ClientHandle, max_bytes: int) -> None:
    """Replace viser's upload handlers of ``client``'s GUI (where a tab's own upload buttons live)
    by guarded ones (see the module). Call it before the tab's buttons are made."""
    gui: Any = client.gui
    interface: Any = client._websock_connection  # viser registers the tab's GUI handlers there
    start, part = gui._handle_file_transfer_start, gui._handle_file_transfer_part
    states: dict[str, dict[str, Any]] = gui._current_file_upload_states

    def tell(text: str) -> None:
        try:
            client.add_notification("Upload refused", text, auto_close_seconds=None, color="red")
        except Exception:  # the tab may be gone
            pass

    def guarded_start(client_id: int, message: _messages.FileTransferStartUpload) -> None:
        button = gui._gui_input_handle_from_uuid.get(message.source_component_uuid)
        in_flight = sum(1 for s in list(states.values()) if s.get("client_id") == client_id)
        refusal = upload_refusal(message, max_bytes, button, in_flight)
        if refusal is not None:
            tell(f"{message.filename[:80]}: {refusal}")
            return
        start(client_id, message)

    def guarded_part(client_id: int, message: _messages.FileTransferPart) -> None:
        state = states.get(message.transfer_uuid)
        if state is None:
            return  # unknown or finished
        if state["transferred_bytes"] + len(message.content) > state["total_bytes"]:
            states.pop(message.transfer_uuid, None)
            tell(f"{state['filename'][:80]}: more bytes arrived than the upload declared")
            return
        part(client_id, message)

    interface.unregister_handler(_messages.FileTransferStartUpload, start)
    interface.unregister_handler(_messages.FileTransferPart, part)
    interface.register_handler(_messages.FileTransferStartUpload, guarded_start)
    interface.register_handler(_messages.FileTransferPart, guarded_part)
