"""``wmr-ftc report RESULT.npz|CAMPAIGN_DIR --html [--out FILE]``: the interactive report
(:mod:`wmr_ftc.html_report`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import ConfigError
from ..html_report import write_html
from ..scenario_format import laws_as_recorded
from .common import note_recorded_laws, out_path


def _cmd_report(args: argparse.Namespace) -> int:
    if not args.html:
        raise ConfigError("`report`: choose a format: --html (a self-contained interactive page)")
    if Path(args.source).is_file():   # a result: its law need not be importable (write_html reads it so too)
        with laws_as_recorded(args.source) as record:
            path = write_html(args.source, args.out)
        note_recorded_laws(record)
    else:
        path = write_html(args.source, args.out)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB, opens offline)")
    return 0


def register_cli(sub: argparse._SubParsersAction, groups: dict) -> None:
    p = sub.add_parser("report", help="interactive HTML report of a result.npz or a campaign directory")
    p.add_argument("source", help="result file (result.npz) or campaign directory")
    p.add_argument("--html", action="store_true", help="write one self-contained HTML file (plotly, no CDN)")
    p.add_argument("--out", type=out_path, default=None, help="output file (default RESULT.html, or DIR/report.html)")
    p.set_defaults(func=_cmd_report)


__all__ = ["register_cli"]
