"""The one exception of the ASTERIX reader.

It lives in its own module because every layer raises it (container
parsing, framing detection, the record decoder, the public reader) and the
layers must not import each other in a circle.  Import it from
:mod:`pipeline.asterix`.
"""

from __future__ import annotations

__all__ = ["AsterixError"]


class AsterixError(Exception):
    """An ASTERIX file cannot be read at all (message names the file)."""
