"""Screenshot and measure MLflow / optuna-dashboard pages in headless Chromium (DevTools protocol).

Run ``mlflow server`` and ``optuna-dashboard`` on the demo's stores first (README,
"Looking at results"), then for example::

    python docs/screenshots/shoot.py URL out.png --wait "document.querySelector('canvas')"
    python docs/screenshots/shoot.py URL out.png --eval "document.body.scrollHeight"

``--wait`` is a JavaScript expression polled until it is truthy (then the page
gets ``--settle-s`` more seconds); ``--click`` texts are clicked in order (the
first element whose text is exactly that); ``--eval`` expressions are printed
after the clicks, as JSON. Only aiohttp (in the tune extra, through MLflow) and
Debian's ``chromium`` are needed.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import aiohttp

TYPE_JS = """(hint, text) => {
  const box = [...document.querySelectorAll('input')].find(
    e => (e.placeholder || '').includes(hint));
  if (!box) return false;
  const set = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, 'value').set;
  set.call(box, text); box.dispatchEvent(new Event('input', {bubbles: true})); return true;
}"""

CLICK_JS = """(text) => {
  const all = [...document.querySelectorAll('button, a, span, div, label, [role=tab]')];
  const hit = all.filter(e => e.innerText && e.innerText.trim() === text).pop();
  if (!hit) return false;
  hit.scrollIntoView(); hit.click(); return true;
}"""


class Page:
    """One Chromium tab driven over the DevTools websocket."""

    def __init__(self, ws: aiohttp.ClientWebSocketResponse) -> None:
        self.ws, self.next_id = ws, 0

    async def call(self, method: str, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        await self.ws.send_json({"id": self.next_id, "method": method, "params": params})
        while True:
            message = await self.ws.receive_json()
            if message.get("id") == self.next_id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})

    async def evaluate(self, expression: str) -> Any:
        result = await self.call("Runtime.evaluate", expression=expression,
                                 returnByValue=True, awaitPromise=True)
        return result.get("result", {}).get("value")

    async def wait_for(self, expression: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                if await self.evaluate(f"!!({expression})"):
                    return True
            except RuntimeError:
                pass
            await asyncio.sleep(0.5)
        return False


async def shoot(args: argparse.Namespace, port: int) -> None:
    width, height = (int(v) for v in args.window_size.split(","))
    async with aiohttp.ClientSession() as session:
        for _ in range(100):
            try:
                async with session.put(f"http://127.0.0.1:{port}/json/new?about:blank") as r:
                    target = await r.json()
                break
            except aiohttp.ClientError:
                await asyncio.sleep(0.2)
        else:
            raise RuntimeError("chromium did not open its DevTools port")
        async with session.ws_connect(target["webSocketDebuggerUrl"], max_msg_size=0) as ws:
            page = Page(ws)
            await page.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                            deviceScaleFactor=1, mobile=False)
            await page.call("Page.navigate", url=args.url)
            found = await page.wait_for(args.wait or "document.readyState === 'complete'",
                                        args.timeout_s)
            if not found:
                print(f"warning: --wait never held: {args.wait}", file=sys.stderr)
            await asyncio.sleep(args.settle_s)
            if args.search:
                hint, _, text = args.search.rpartition("=")
                typed = await page.evaluate(
                    f"({TYPE_JS})({json.dumps(hint)}, {json.dumps(text)})")
                print(f"search {args.search!r}: {typed}", file=sys.stderr)
                await asyncio.sleep(args.settle_s)
            for script in args.js:
                await page.evaluate(script)
                await asyncio.sleep(args.settle_s)
            for label in args.click_label:
                selector = json.dumps(f"[aria-label={json.dumps(label)}]")
                clicked = await page.evaluate(
                    f"(() => {{ const b = document.querySelector({selector});"
                    " if (b) b.click(); return !!b; })()")
                print(f"click [aria-label={label!r}]: {clicked}", file=sys.stderr)
                await asyncio.sleep(args.settle_s)
            for text in args.click:
                clicked = await page.evaluate(f"({CLICK_JS})({json.dumps(text)})")
                print(f"click {text!r}: {clicked}", file=sys.stderr)
                await asyncio.sleep(args.settle_s)
            for expression in args.eval:
                print(json.dumps(await page.evaluate(expression)))
            if args.out:
                shot = await page.call("Page.captureScreenshot", format="png")
                Path(args.out).write_bytes(base64.b64decode(shot["data"]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("url")
    parser.add_argument("out", nargs="?", help="PNG to write (none: only --eval)")
    parser.add_argument("--window-size", default="1400,900")
    parser.add_argument("--wait", help="JS expression to wait for")
    parser.add_argument("--timeout-s", type=float, default=60.0)
    parser.add_argument("--settle-s", type=float, default=3.0)
    parser.add_argument("--click", action="append", default=[])
    parser.add_argument("--js", action="append", default=[],
                        help="JS run before the clicks (e.g. to type into a search box)")
    parser.add_argument("--search", help="PLACEHOLDER=TEXT: type TEXT into the input "
                        "whose placeholder contains PLACEHOLDER")
    parser.add_argument("--click-label", action="append", default=[],
                        help="click the element with this aria-label (e.g. Close)")
    parser.add_argument("--eval", action="append", default=[])
    parser.add_argument("--port", type=int, default=9333)
    args = parser.parse_args()
    browser = shutil.which("chromium") or "chromium"
    with tempfile.TemporaryDirectory() as profile:
        process = subprocess.Popen(
            [browser, "--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={profile}",
             f"--remote-debugging-port={args.port}", f"--window-size={args.window_size}",
             "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            asyncio.run(shoot(args, args.port))
        finally:
            process.terminate()
            process.wait(timeout=30)


if __name__ == "__main__":
    main()
