#!/usr/bin/env python3
"""Screenshot of an HTML report with headless Chromium (Debian's ``chromium`` package).

Usage:  python tools/screenshot_report.py REPORT.html --out shot.png [--width 1280] [--height 2000]
        python tools/screenshot_report.py REPORT.html --out shot.png --full-page

``--height`` is the window height, so a large one captures more of the page;
``--full-page`` sets it to the page's own height (estimated from its figures and tables,
capped by ``--max-height``). Errors are one line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import base64
import re
import shutil
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_browser() -> str:
    """Path of a Chromium executable, or SystemExit with how to install one."""
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    raise SystemExit("error: chromium not found; install it with 'sudo apt-get install -y chromium' (Debian)")


def estimate_height(report: Path, width: int) -> int:
    """A rough height [px] of the page at ``width``: embedded figures at their scaled size,
    table rows and text lines at fixed heights, plus a margin."""
    text = report.read_text(encoding="utf-8", errors="replace")
    content = min(width, 1200) - 40
    height = 400
    for data in re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text):
        w, h = _png_size(base64.b64decode(data[:64] + "=" * (-len(data[:64]) % 4)))
        height += int(h * min(1.0, content / w)) + 60 if w else 400
    height += 26 * len(re.findall(r"<tr>", text.split("<details>")[0]))  # rows folded away count little
    height += 24 * text.count("<details>") + 40 * text.count("<h2>")
    for pre in re.findall(r"<pre>(.*?)</pre>", text, flags=re.S):
        height += 15 * (pre.count("\n") + 1) + 30
    return height


def _png_size(head: bytes) -> tuple[int, int]:
    if head[:8] != b"\x89PNG\r\n\x1a\n" or len(head) < 24:
        return 0, 0
    return struct.unpack(">II", head[16:24])


def screenshot(report: Path, out: Path, width: int, height: int, browser: str) -> Path:
    """Run headless Chromium on ``file://report`` and write the window to ``out``."""
    with tempfile.TemporaryDirectory(prefix="shot-") as profile:
        cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
               f"--user-data-dir={profile}", f"--screenshot={out.resolve()}", f"--window-size={width},{height}",
               report.resolve().as_uri()]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    if proc.returncode != 0 or not out.is_file():
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise SystemExit(f"error: chromium failed (exit {proc.returncode}): {last}")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("report", type=Path, help="the HTML file, e.g. runs/x/report.html")
    p.add_argument("--out", type=Path, required=True, help="PNG to write")
    p.add_argument("--width", type=int, default=1280, help="window width [px] (default 1280)")
    p.add_argument("--height", type=int, default=2000, help="window height [px] (default 2000)")
    p.add_argument("--full-page", action="store_true", help="window as tall as the page (estimated)")
    p.add_argument("--max-height", type=int, default=16000, help="cap of --full-page [px] (default 16000)")
    args = p.parse_args(argv)
    try:
        if not args.report.is_file():
            raise SystemExit(f"error: {args.report} is not a file; give the report.html written by 'icl_sumo report'")
        if args.out.suffix.lower() != ".png" or not args.out.resolve().parent.is_dir():
            raise SystemExit(f"error: --out {args.out} must be a .png in an existing folder")
        height = min(estimate_height(args.report, args.width), args.max_height) if args.full_page else args.height
        shot = screenshot(args.report, args.out, args.width, height, find_browser())
    except SystemExit as exc:
        print(exc, file=sys.stderr)
        return 2
    print(f"wrote {shot} ({args.width} x {height} px)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
