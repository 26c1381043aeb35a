"""flatslip's reference plugins. Each module registers one component through the
``flatslip`` entry-point group, exactly as a third-party distribution would."""
