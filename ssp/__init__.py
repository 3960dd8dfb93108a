"""ssp: the project's systems (``catalogue.py``) as SSP sources (``<system>/SystemStructure.ssd``,
written by ``generate.py``) and the reference result of ``sine_facac`` (``sine_facac/reference.csv``,
written by ``reference.py``), installed as package data so that ``dmservo build`` packs them, and
the tests find them, from a wheel too."""
from pathlib import Path

#: the folder holding one ``<system>/SystemStructure.ssd`` per system
SOURCES = Path(__file__).resolve().parent
