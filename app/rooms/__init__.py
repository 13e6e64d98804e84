"""Workshop rooms: a facilitator puts one scenario before the room, participants submit their
weights, and the room sees what everyone's weights decide (:class:`RoomService`)."""
