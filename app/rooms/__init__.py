"""Workshop rooms: a facilitator puts one scenario before the room, participants submit their
weights and answer the room's pairs of paths, and the room sees what everyone's weights decide
and what their choices reveal (:class:`RoomService`)."""
