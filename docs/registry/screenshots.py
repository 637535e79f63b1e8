"""Screenshot MLflow UI pages with a headless Chromium driven over its DevTools port.

MLflow 3.18's registry pages open under a "new Model Registry UI" dialog and an
Assistant side panel; this script waits for each page, clicks every button
labelled Close, then captures the page (1400 x 900). Start Chromium first::

    chromium --headless --no-sandbox --remote-debugging-port=9333 \
        --user-data-dir=/tmp/chrome about:blank &
    python docs/registry/screenshots.py 9333 OUT.png URL [OUT.png URL ...]

Needs ``aiohttp`` (installed with MLflow).
"""

from __future__ import annotations

import asyncio
import base64
import json
import sys
import urllib.request
from typing import Any

#: Clicks the buttons whose label or text says Close; returns their labels.
CLOSE_JS = """(() => {
  const hits = [];
  for (const b of document.querySelectorAll('button')) {
    const label = (b.getAttribute('aria-label') || '') + ' ' + b.textContent;
    if (/close/i.test(label)) { b.click(); hits.push(label.trim()); }
  }
  return hits;
})()"""
PAGE_WAIT_S = 12
WIDTH, HEIGHT = 1400, 900


class DevTools:
    """One DevTools websocket and numbered calls on it."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.next_id = 0

    async def call(self, method: str, **params: Any) -> dict[str, Any]:
        """Send ``method`` and wait for its answer (events in between are skipped)."""
        self.next_id += 1
        await self.ws.send_json({"id": self.next_id, "method": method, "params": params})
        while True:
            message = json.loads((await self.ws.receive()).data)
            if message.get("id") == self.next_id:
                return message.get("result", {})


async def capture(port: int, pages: list[tuple[str, str]]) -> None:
    """Navigate to each URL, close the dialogs, write the PNG."""
    import aiohttp

    tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json"))
    ws_url = next(t["webSocketDebuggerUrl"] for t in tabs if t["type"] == "page")
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(ws_url, max_msg_size=0) as ws:
            tools = DevTools(ws)
            await tools.call("Emulation.setDeviceMetricsOverride", width=WIDTH, height=HEIGHT,
                             deviceScaleFactor=1, mobile=False)
            for out, url in pages:
                await tools.call("Page.navigate", url=url)
                await asyncio.sleep(PAGE_WAIT_S)
                for _ in range(2):  # the side panel's button shows once the dialog is gone
                    await tools.call("Runtime.evaluate", expression=CLOSE_JS, returnByValue=True)
                    await asyncio.sleep(2)
                shot = await tools.call("Page.captureScreenshot", format="png")
                with open(out, "wb") as handle:
                    handle.write(base64.b64decode(shot["data"]))
                print(f"wrote {out} ({url})")


if __name__ == "__main__":
    args = sys.argv[2:]
    asyncio.run(capture(int(sys.argv[1]), list(zip(args[::2], args[1::2]))))
