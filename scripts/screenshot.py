#!/usr/bin/env python
"""Render a Rerun recording in the web viewer and save a screenshot (the README's viewer image).

    .venv/bin/python scripts/screenshot.py out/demo/demo.rrd --out docs/images/viewer.png --frame 120

How: `rerun --serve-web` serves the recording on localhost only (`--bind 127.0.0.1`), and Debian's
`chromium`, driven headless by Playwright with a software WebGL (SwiftShader), opens the wasm viewer and
waits for it to load before taking the picture; a plain `chromium --screenshot` fires while the viewer
still says "Starting viewer…". Needs `apt-get install chromium` and `pip install playwright` (no
browser download: the system chromium is used). Not needed by the tests or CI.
"""

from __future__ import annotations

import argparse
import functools
import http.server
import os
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
from pathlib import Path

CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run", "--disable-quic", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, proc: subprocess.Popen, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"rerun server exited with {proc.returncode}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.2)
    raise SystemExit(f"rerun server did not listen on 127.0.0.1:{port}")


class _CorsHandler(http.server.SimpleHTTPRequestHandler):
    """Static files for the viewer page on another localhost port: it fetches them cross-origin."""

    def end_headers(self):
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, *args):
        pass


def serve_file_dir(directory: Path) -> tuple[http.server.ThreadingHTTPServer, int]:
    handler = functools.partial(_CorsHandler, directory=str(directory))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd, httpd.server_address[1]


def wait_until_loaded(page, width: int, height: int, timeout: float, every: float = 5.0) -> None:
    """While the recording streams in, the viewer follows it: the time cursor at the bottom keeps moving.
    Two identical pictures of the time bar `every` seconds apart mean it has all the data."""
    clip = {"x": 0, "y": height - 28, "width": width, "height": 28}
    last, deadline = None, time.monotonic() + timeout
    while time.monotonic() < deadline:
        now = page.screenshot(clip=clip)
        if now == last:
            return
        last = now
        page.wait_for_timeout(every * 1000)
    print(f"warning: the recording was still loading after {timeout:.0f} s", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("--out", type=Path, default=Path("docs/images/viewer.png"))
    ap.add_argument("--frame", type=int, default=None, help="frame to show (default: the last one)")
    ap.add_argument("--size", default="1600x1000", help="viewport WxH in CSS pixels")
    ap.add_argument("--wait", type=float, default=40.0, help="seconds to let the wasm viewer start")
    ap.add_argument("--max-wait", type=float, default=600.0,
                    help="at most this long for the recording to finish loading")
    ap.add_argument("--settle", type=float, default=20.0,
                    help="seconds after moving the time cursor: JPEG frames decode in the page, and "
                         "until they do the viewer shows the previous one faded")
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    args = ap.parse_args(argv)

    from playwright.sync_api import sync_playwright  # the `viz` tooling, imported only here

    from streamer.sinks import stop_server

    if not args.rrd.exists():
        raise SystemExit(f"{args.rrd}: no such recording")
    width, height = (int(v) for v in args.size.lower().split("x"))
    web, grpc = free_port(), free_port()
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    # The viewer downloads the .rrd over HTTP (one bulk read, much faster than replaying it through the
    # gRPC proxy); `rerun --serve-web` only hosts the viewer page, on localhost.
    httpd, file_port = serve_file_dir(args.rrd.resolve().parent)
    server = subprocess.Popen(
        [sys.executable, "-m", "rerun", "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(web),
         "--port", str(grpc)],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
        start_new_session=True,  # `python -m rerun` runs the server as its child: stop_server ends both
    )
    try:
        wait_port(web, server)
        source = f"http://127.0.0.1:{file_port}/{urllib.parse.quote(args.rrd.name)}"
        url = f"http://127.0.0.1:{web}/?url={urllib.parse.quote(source, safe='')}"
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=args.chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(url)
            page.wait_for_timeout(args.wait * 1000)
            wait_until_loaded(page, width, height, args.max_wait)
            if args.frame is not None:
                # The time cursor opens at the end, and the viewer URL's #when= works only for server
                # datasets: type the frame into the time field at the right end of the collapsed time panel.
                page.mouse.click(width - 45, height - 14, click_count=3)
                page.keyboard.press("Control+A")
                page.keyboard.type(str(args.frame))
                page.keyboard.press("Enter")
                page.mouse.move(width // 4, 12)  # off the views: no hover tooltip in the picture
                page.wait_for_timeout(args.settle * 1000)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(args.out))
            browser.close()
    finally:
        httpd.shutdown()
        stop_server(server, timeout=10)
    print(f"wrote {args.out} ({url})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
