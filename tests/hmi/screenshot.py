"""Regenerate the HMI screenshot in the docs: ``python -m tests.hmi.screenshot [docs/hmi.svg]``.

The HMI on an 80×24 terminal, against the real lockstep controller behind the real endpoint (as in the
tests), taken mid-run: a pick in progress, some devices picked, some missed.
"""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

from hmi_cli.app import HmiApp
from tests.hmi.harness import TOKEN, LiveCell, screen_text, wait_for


def take(target: Path) -> None:
    live = LiveCell(n_devices=24, speed=4.0)

    async def main() -> None:
        app = HmiApp(live.url, TOKEN)
        async with app.run_test(size=(80, 24)) as pilot:
            def mid_run() -> bool:
                s = app.status
                return s is not None and s.state in ("approach", "track", "grip", "lift", "place") \
                    and s.counters.picked >= 4 and bool(s.counters.missed)

            await wait_for(pilot, mid_run, "a run with picks and misses", timeout_s=120.0)
            await pilot.pause(0.05)
            app.save_screenshot(target.name, str(target.parent))
            print(screen_text(app))

    try:
        asyncio.run(main())
    finally:
        live.close()


if __name__ == "__main__":
    take(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/hmi.svg"))
