"""fmus.scenario: the paper's reference and disturbance signals, and their FMU ServoScenario."""
