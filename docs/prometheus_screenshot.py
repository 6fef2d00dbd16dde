"""Screenshot of Prometheus' own graph page for one expression, in headless Chromium (Debian's `chromium`).

    .venv/bin/python docs/prometheus_screenshot.py docs/prometheus-graph.png \\
        --url http://127.0.0.1:9090 --expr 'sum by (robot) (rate(fleet_episodes_stored_total[30s]))'

Needs `apt-get install chromium` and `pip install playwright` (no browser download: it drives
/usr/bin/chromium), like docs/screenshot.py. docs/operations.md says how the figure was made.
"""

from __future__ import annotations

import argparse
import urllib.parse

from playwright.sync_api import sync_playwright

FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--url", default="http://127.0.0.1:9090", help="Prometheus")
    ap.add_argument("--expr", required=True)
    ap.add_argument("--range", default="10m", help="the graph's time range")
    ap.add_argument("--size", default="1400x900")
    args = ap.parse_args()
    w, h = (int(x) for x in args.size.split("x"))
    query = urllib.parse.urlencode({"g0.expr": args.expr, "g0.tab": "0", "g0.range_input": args.range})
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=FLAGS)
        page = browser.new_page(viewport={"width": w, "height": h})
        # Wherever this build's graph page is: Debian's package redirects / to the classic UI's.
        page.goto(f"{args.url}/")
        page.goto(f"{page.url.split('?')[0]}?{query}")
        page.wait_for_selector(".rickshaw_graph path, .graph-chart canvas", timeout=30_000)
        page.wait_for_timeout(1500)  # the legend is drawn after the lines
        page.screenshot(path=args.out)
        browser.close()


if __name__ == "__main__":
    main()
