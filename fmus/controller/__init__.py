"""dmservo_controller: the ACAC / FACAC law (eqs. 13-17) and its FMU AcacController."""
