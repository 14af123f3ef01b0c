#!/usr/bin/env python3
"""Screenshot of an HTML report with headless Chromium (Debian's ``chromium`` package).

Usage:  python tools/screenshot_report.py REPORT.html --out shot.png [--width 1280] [--height 2000]
        python tools/screenshot_report.py REPORT.html --out shot.png --full-page

``--height`` is the window height, so a large one captures more of the page;
``--full-page`` captures a window of ``--max-height`` px and cuts the empty bottom off, so
the image is as tall as the page (up to that cap). Errors are one line on stderr with
exit code 2.
"""

from __future__ import annotations

import argparse
import shutil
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


def trim_bottom(png: Path, margin: int = 24) -> int:
    """Cut the empty bottom of a screenshot (rows of the bottom row's colour), keeping
    ``margin`` px; returns the new height."""
    import numpy as np
    from PIL import Image

    with Image.open(png) as im:
        rgb = np.asarray(im.convert("RGB"))
    filled = np.flatnonzero((rgb != rgb[-1:, :1, :]).any(axis=(1, 2)))
    height = min(len(rgb), int(filled[-1]) + 1 + margin) if len(filled) else len(rgb)
    Image.fromarray(rgb[:height]).save(png)
    return height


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
    p.add_argument("--full-page", action="store_true", help="capture the whole page (up to --max-height)")
    p.add_argument("--max-height", type=int, default=16000, help="cap of --full-page [px] (default 16000)")
    args = p.parse_args(argv)
    try:
        if not args.report.is_file():
            raise SystemExit(f"error: {args.report} is not a file; give the report.html written by 'icl_sumo report'")
        if args.out.suffix.lower() != ".png" or not args.out.resolve().parent.is_dir():
            raise SystemExit(f"error: --out {args.out} must be a .png in an existing folder")
        height = args.max_height if args.full_page else args.height
        shot = screenshot(args.report, args.out, args.width, height, find_browser())
        height = trim_bottom(shot) if args.full_page else height
    except SystemExit as exc:
        print(exc, file=sys.stderr)
        return 2
    print(f"wrote {shot} ({args.width} x {height} px)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
