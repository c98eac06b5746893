"""ASTERIX recordings in: CAT048 monoradar target reports to plot tables.

Entry points: :func:`read_asterix` (one recording), :func:`read_many` (several,
in parallel processes), :func:`check_asterix` (framing only, nothing decoded).
The layers, from bytes to columns: ``framing`` (with ``blocks``, ``records``,
``pcap``, ``udp``) finds the data blocks; ``spec`` is the pyasteryx
specification; ``decode`` turns CAT048 records into raw item values;
``columns`` scales them and maps SAC/SIC to radar ids; ``dates`` gives each
record its calendar day; ``reader`` ties them together and documents the
output columns.  Every layer raises :class:`pipeline.errors.AsterixError`.
"""
from pipeline.asterix.reader import (ASTERIX_SUFFIXES, OUTPUT_SCHEMA, AsterixError, AsterixResult,
                                     check_asterix, is_asterix_path, read_asterix, read_many)

__all__ = ["ASTERIX_SUFFIXES", "OUTPUT_SCHEMA", "AsterixError", "AsterixResult", "check_asterix",
           "is_asterix_path", "read_asterix", "read_many"]
