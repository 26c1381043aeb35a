"""flatslip plugins.planners."""
