"""The HTML report of a run: one self-contained page.

Entry point: :func:`write_report`.  ``data`` gathers what the page shows from
the store (read-only), ``figures`` draws the PNGs (matplotlib, imported only
here), ``page`` lays out the sections.
"""
from pipeline.report.page import SECTIONS, write_report

__all__ = ["SECTIONS", "write_report"]
