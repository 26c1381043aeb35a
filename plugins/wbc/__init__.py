"""flatslip plugins.wbc."""
