"""The FMUs: the plant, the controller, the scenario source and the code they share (``common``)."""
