"""Looking at runs: figures of a recorded run (``plots``), its MCAP rebuilt from the
JSON Lines record (``export``), animations (``animate``), the live Foxglove view
(``live``, a read-only Zenoh node) and the shipped Foxglove layout (``layout``).
It reads records and what the world publishes for viewers; it never starts a run,
and never imports the agents. The channels themselves are the world's
(``world.foxglove_channels``), so a live view and a record show the same messages.
"""
