"""Reporting: run records (`records`), aggregation of records into table data (`aggregate`),
LaTeX/CSV tables (`tables`) and figures (`figures`). Reads files only, never agents."""
