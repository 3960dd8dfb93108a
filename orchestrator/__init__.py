"""dmservo_orchestrator: the SSP co-simulation master on fmpy."""
