"""Who a designer tab is: the network address behind a viser client, for the guess limit."""

from __future__ import annotations

from typing import Any


def peer_address(client: Any) -> str:
    """The IP address of ``client``'s websocket peer (a ``viser.ClientHandle``).

    viser 1.1 does not publish it: it is read from the websocket connection that the viser server
    keeps per client id. A tab whose connection is already gone, or a viser that keeps it elsewhere,
    is named by its client id instead (that tab's guesses are then counted on their own).
    """
    try:
        connections = client._viser_server._websock_server._live_connections
        remote = connections[client.client_id].remote_address
        return str(remote[0])
    except (AttributeError, KeyError, IndexError, TypeError):
        return f"viser-client-{getattr(client, 'client_id', '?')}"


MAX_MESSAGE_BYTES = 2 * 1024 * 1024
"""The largest websocket message the designer takes from a browser: viser's client sends uploads
in parts of 512 KiB and every other message is small (viser itself allows 50 MB)."""


def limit_message_size(client: Any, max_bytes: int = MAX_MESSAGE_BYTES) -> bool:
    """Cap the size of one websocket message from ``client``; False when its connection is not found.

    A larger message closes the connection (websocket close code 1009, "message too big")."""
    try:
        connection = client._viser_server._websock_server._live_connections[client.client_id]
        connection.protocol.max_message_size = max_bytes
    except (AttributeError, KeyError, TypeError):
        return False
    return True
