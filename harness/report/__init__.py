"""Reports of a run: summary.json, junit.xml, report.html (figures from per-bin envelopes) and the
streamed per-second attitude series that Monte Carlo aggregates."""
from harness.report.collect import FigureData
from harness.report.html import RecordingInfo
from harness.report.series_file import SERIES_FILE, AttitudeSeries, SeriesWriter, load_series
from harness.report.writers import junit_document, junit_xml, summary_json, write_reports

__all__ = ["AttitudeSeries", "FigureData", "RecordingInfo", "SERIES_FILE", "SeriesWriter", "junit_document",
           "junit_xml", "load_series", "summary_json", "write_reports"]
