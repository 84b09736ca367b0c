"""Render HTML reports in headless Chromium and fail on missing images or broken links.

    .venv/bin/python scripts/check_html.py [PAGE.html ...] [--screenshots DIR]

Default pages: every `*.html` tracked under `reports/`. Each page is loaded from disk in a
real browser (Playwright driving the system's Chromium: Debian's `chromium` package,
`pip install playwright`; no browser download); every `<img>` must have decoded (natural
width > 0), every local link (`href` without a scheme) must point at an existing file, and
the page must log no failed request. Without Chromium or Playwright it says so and exits 3,
so a check that could not run is never read as a pass. Exit 1 lists each problem.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path
from urllib.parse import unquote, urlparse

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = ("chromium", "chromium-browser", "google-chrome")


def find_chromium() -> str | None:
    for name in CHROMIUM:
        path = shutil.which(name)
        if path:
            return path
    return None


def default_pages() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "reports/*.html", "reports/**/*.html"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout.split()
    return [ROOT / p for p in sorted(set(out))]


JS = """() => {
  const imgs = [...document.images].map(i => ({src: i.getAttribute('src').slice(0, 80),
    ok: i.complete && i.naturalWidth > 0}));
  const links = [...document.querySelectorAll('a[href]')].map(a => a.getAttribute('href'));
  return {imgs, links, width: document.documentElement.scrollWidth,
          viewport: window.innerWidth};
}"""


def check_page(page, path: Path, shots: Path | None) -> list[str]:
    """Problems of one page, each a line naming the page."""
    failed: list[str] = []
    page.on("requestfailed", lambda r: failed.append(r.url))
    page.goto(path.resolve().as_uri(), wait_until="load")
    info = page.evaluate(JS)
    rel = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    problems = [f"{rel}: image not rendered: {i['src']}" for i in info["imgs"] if not i["ok"]]
    problems += [f"{rel}: failed request {unquote(u)}" for u in failed]
    for href in info["links"]:
        u = urlparse(href)
        if u.scheme or href.startswith("#"):
            continue
        target = (path.parent / unquote(u.path)).resolve()
        if not target.exists():
            problems.append(f"{rel}: broken link {href}")
    if info["width"] > info["viewport"] * 1.05:
        problems.append(f"{rel}: wider than the window ({info['width']} px > "
                        f"{info['viewport']} px): a table runs off the page")
    if shots is not None:
        shots.mkdir(parents=True, exist_ok=True)
        name = str(rel).replace("/", "__").removesuffix(".html") + ".png"
        page.screenshot(path=str(shots / name), full_page=False)
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pages", nargs="*", type=Path)
    ap.add_argument("--screenshots", type=Path, default=None,
                    help="write a screenshot of each page's first screen here")
    args = ap.parse_args(argv)
    exe = find_chromium()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("check_html: playwright is not installed (pip install playwright)", file=sys.stderr)
        return 3
    if exe is None:
        print("check_html: no Chromium found (apt-get install chromium)", file=sys.stderr)
        return 3
    pages = args.pages or default_pages()
    problems: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=["--no-sandbox"])
        for path in pages:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            problems += check_page(page, path, args.screenshots)
            page.close()
        browser.close()
    for p in problems:
        print(p)
    print(f"check_html: {len(pages)} page(s), {len(problems)} problem(s)")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
