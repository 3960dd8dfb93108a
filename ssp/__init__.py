"""dmservo_ssp: the paper's four systems as SSP sources (``<system>/SystemStructure.ssd``, written by
``generate.py``), installed as package data so that ``dmservo build`` packs them from a wheel too."""
from pathlib import Path

#: the folder holding one ``<system>/SystemStructure.ssd`` per system
SOURCES = Path(__file__).resolve().parent
