"""flatslip plugins.terrain: terrain providers."""
