"""The reproduction report: report.md / report.html with PNG figures, tables and a discussion."""

from ssmpc.report.writer import (
    discussion,
    render_html,
    render_markdown,
    report_blocks,
    write_figures,
    write_report,
)

__all__ = ["discussion", "render_html", "render_markdown", "report_blocks", "write_figures", "write_report"]
