"""Screenshot of the served Rerun web viewer, in headless Chromium (Debian's `chromium`).

    .venv/bin/fleet demo --viewer --retrain-after 200 &     # or any fleet with `fleet viewer --serve`
    .venv/bin/python docs/screenshot.py docs/fleet-viewer.png --wait 40

Needs `apt-get install chromium` and `pip install playwright` (no browser download: it drives
/usr/bin/chromium). The wasm viewer takes a while to load and draw, hence the wait.
"""

from __future__ import annotations

import argparse
import urllib.parse

from playwright.sync_api import sync_playwright

FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--web-port", type=int, default=9090)
    ap.add_argument("--grpc-port", type=int, default=9876)
    ap.add_argument("--wait", type=float, default=30.0, help="seconds to let the viewer load and draw")
    ap.add_argument("--size", default="1800x1000")
    args = ap.parse_args()
    w, h = (int(x) for x in args.size.split("x"))
    grpc = urllib.parse.quote(f"rerun+http://127.0.0.1:{args.grpc_port}/proxy", safe="")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=FLAGS)
        page = browser.new_page(viewport={"width": w, "height": h})
        page.goto(f"http://127.0.0.1:{args.web_port}/?url={grpc}")
        page.wait_for_timeout(args.wait * 1000)
        page.screenshot(path=args.out, timeout=180_000)
        browser.close()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
