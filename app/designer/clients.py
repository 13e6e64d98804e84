"""A designer tab's websocket connection: who it is (the network address behind a viser client,
for the guess limit and the tab limits) and how large a message it may send.

viser 1.1 publishes neither: both go through the websocket connection that the viser server keeps
per client id (:func:`_connection`).
"""

from __future__ import annotations

from typing import Any


def _connection(client: Any) -> Any:
    """The websockets connection of ``client`` (a ``viser.ClientHandle``), or None when it is
    gone or viser keeps it elsewhere."""
    try:
        return client._viser_server._websock_server._live_connections[client.client_id]
    except (AttributeError, KeyError, TypeError):
        return None


def peer_address(client: Any) -> str:
    """The IP address of ``client``'s websocket peer. A tab whose connection is already gone, or a
    viser that keeps it elsewhere, is named by its client id instead (that tab is then counted on its own)."""
    try:
        return str(_connection(client).remote_address[0])
    except (AttributeError, IndexError, TypeError):
        return f"viser-client-{getattr(client, 'client_id', '?')}"


MAX_MESSAGE_BYTES = 2 * 1024 * 1024
"""The largest websocket message the designer takes from a browser: viser's client sends uploads
in parts of 512 KiB and every other message is small (viser itself allows 50 MB)."""


def limit_message_size(client: Any, max_bytes: int = MAX_MESSAGE_BYTES) -> bool:
    """Cap the size of one websocket message from ``client``; False when its connection is not found.

    A larger message closes the connection (websocket close code 1009, "message too big")."""
    connection = _connection(client)
    if connection is None:
        return False
    connection.protocol.max_message_size = max_bytes
    return True
