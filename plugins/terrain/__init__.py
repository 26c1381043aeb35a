"""flatslip plugins.terrain: terrain providers, one module each (``blind``: ``none``; ``known_map``: ``map``)."""
