"""fmus.plant: the dual-motor servo plant (pure model, integrator, reference simulator, FMU)."""
