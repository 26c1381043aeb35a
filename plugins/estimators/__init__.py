"""flatslip plugins.estimators."""
