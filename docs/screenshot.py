"""Screenshot a web page in headless Chromium after it has rendered, after clicks and visits.

    python docs/screenshot.py URL OUT.png [--wait S] [--size 1600x1000] [--step click:TEXT | css:SELECTOR | type:TEXT | goto:URL ...]

The MLflow UI draws its charts after the page has loaded, and its workflow switch
("GenAI" or "Model training") is a choice the user clicks, so a plain
``chromium --screenshot`` catches spinners. This drives Chromium over the DevTools
protocol: it loads URL, waits ``--wait`` seconds of real time, then runs each
``--step`` in order, waiting again after each: ``click:TEXT`` clicks the element whose
text or ``aria-label`` is TEXT, ``css:SELECTOR`` clicks every element it selects (up
to 20, e.g. the buttons that unfold nested runs), ``type:TEXT`` types TEXT and Enter into the page's first
search box, ``goto:URL`` loads another page in the same session (the UI keeps the choices
clicked before). Then it saves the window. The images
under ``docs/`` were taken with it; the README lists the commands.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import aiohttp

CLICK = """(text) => {
  const nodes = [...document.querySelectorAll('button, [role=button], [role=tab], a, span, div')];
  const hit = nodes.find((n) => n.getAttribute('aria-label') === text)
    || nodes.find((n) => n.childElementCount === 0 && n.textContent.trim() === text)
    || nodes.find((n) => n.textContent.trim() === text);
  if (!hit) return false;
  (hit.closest('button, [role=button], [role=tab], a') || hit).click();
  return true;
}"""
CLICK_ALL = """(selector) => {
  const nodes = [...document.querySelectorAll(selector)].slice(0, 20);
  nodes.forEach((n) => n.click());
  return nodes.length > 0;
}"""
FOCUS_SEARCH = """(unused) => {
  const box = document.querySelector('input[placeholder^="Search"], input[type=search]');
  if (!box) return false;
  box.focus();
  return true;
}"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Page:
    """One DevTools session on a page target."""

    def __init__(self, ws: aiohttp.ClientWebSocketResponse) -> None:
        self.ws, self.next_id = ws, 0

    async def call(self, method: str, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        await self.ws.send_str(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            message = json.loads((await self.ws.receive()).data)
            if message.get("id") == self.next_id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})

    async def run(self, function: str, argument: str) -> Any:
        result = await self.call("Runtime.evaluate", expression=f"({function})({json.dumps(argument)})", returnByValue=True)
        return result.get("result", {}).get("value")


async def _shoot(port: int, url: str, out: Path, wait: float, steps: list[str]) -> None:
    async with aiohttp.ClientSession() as http:
        for _ in range(100):
            try:
                async with http.get(f"http://127.0.0.1:{port}/json/list") as response:
                    targets = [t for t in await response.json() if t["type"] == "page"]
                break
            except aiohttp.ClientError:
                await asyncio.sleep(0.2)
        async with http.ws_connect(targets[0]["webSocketDebuggerUrl"], max_msg_size=0) as ws:
            page = Page(ws)
            await page.call("Page.enable")
            await page.call("Page.navigate", url=url)
            await asyncio.sleep(wait)
            for step in steps:
                action, _, value = step.partition(":")
                if action == "goto":
                    await page.call("Page.navigate", url=value)
                elif action == "css":
                    if not await page.run(CLICK_ALL, value):
                        raise SystemExit(f"error: nothing on the page matches {value!r}")
                elif action == "type":
                    if not await page.run(FOCUS_SEARCH, ""):
                        raise SystemExit("error: the page has no search box")
                    await page.call("Input.insertText", text=value)
                    for kind in ("keyDown", "keyUp"):
                        await page.call("Input.dispatchKeyEvent", type=kind, key="Enter", code="Enter", windowsVirtualKeyCode=13)
                elif not await page.run(CLICK, value):
                    raise SystemExit(f"error: nothing on the page reads {value!r}")
                await asyncio.sleep(wait)
            shot = await page.call("Page.captureScreenshot", format="png")
    out.write_bytes(base64.b64decode(shot["data"]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("url")
    parser.add_argument("out", type=Path)
    parser.add_argument("--wait", type=float, default=8.0, help="seconds to wait after loading and after each click")
    parser.add_argument("--size", default="1600x1000", help="window size, WIDTHxHEIGHT")
    parser.add_argument("--step", action="append", default=[], help="click:TEXT, css:SELECTOR, type:TEXT or goto:URL, in order (repeatable)")
    args = parser.parse_args()
    bad = [s for s in args.step if s.partition(":")[0] not in ("click", "css", "type", "goto")]
    if bad:
        parser.error(f"a step is click:TEXT, css:SELECTOR, type:TEXT or goto:URL, got {bad[0]!r}")
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        raise SystemExit("error: chromium not found (apt-get install -y chromium)")
    port = _free_port()
    width, height = args.size.split("x")
    with tempfile.TemporaryDirectory() as profile:
        proc = subprocess.Popen(
            [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", f"--user-data-dir={profile}",
             f"--remote-debugging-port={port}", f"--window-size={width},{height}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            start = time.monotonic()
            asyncio.run(_shoot(port, args.url, args.out, args.wait, args.step))
            print(f"{args.out}: {args.url} after {time.monotonic() - start:.0f} s")
        finally:
            proc.terminate()
            proc.wait(timeout=30)


if __name__ == "__main__":
    main()
