"""flatslip backends."""
