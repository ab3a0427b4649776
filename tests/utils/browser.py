"""Debian's Chromium as the browser tests and benchmarks launch it (DESIGN.md).

``playwright install`` cannot download a browser on these machines; `make test` installs
Debian's ``chromium`` and these arguments make it render viser's WebGL in software.
"""

from __future__ import annotations

from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
