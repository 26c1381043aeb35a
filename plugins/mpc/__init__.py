"""flatslip plugins.mpc."""
