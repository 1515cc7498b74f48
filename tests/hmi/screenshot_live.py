"""The HMI beside a live `cell run --sim`: ``python -m tests.hmi.screenshot_live [docs/hmi-live.svg]``.

Starts ``cell run --sim`` (lockstep unless ``--realtime``, 20 devices) with a known token, connects the real
HMI (headless, 80×24) to its status endpoint, waits until the cell has picked a few devices and is busy
with the next, saves the screenshot, prints the screen as text, then stops the run with Ctrl-C (SIGINT) —
which also shows that the run still writes its report.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hmi_cli.app import HmiApp
from tests.hmi.harness import screen_text, wait_for

TOKEN = "live-screenshot"


def take(target: Path, realtime: bool = False) -> None:
    out = Path(tempfile.mkdtemp(prefix="cell-live-"))
    env = {**os.environ, "CELL_HMI_TOKEN": TOKEN}
    cmd = [sys.executable, "-m", "cell.cli", "run", "--sim", "--devices", "20", "--seed", "3", "--out", str(out)]
    if not realtime:
        cmd.append("--lockstep")
    run = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)

    async def main() -> None:
        app = HmiApp("ws://127.0.0.1:8765", TOKEN)
        async with app.run_test(size=(80, 24)) as pilot:
            def busy() -> bool:
                s = app.status
                return s is not None and s.counters.picked >= 3 and s.state in ("approach", "track", "grip", "lift",
                                                                                "place")

            await wait_for(pilot, busy, "a live run with picks", timeout_s=240.0)
            await pilot.pause(0.05)
            app.save_screenshot(target.name, str(target.parent))
            print(screen_text(app))

    try:
        time.sleep(2.0)
        asyncio.run(main())
    finally:
        run.send_signal(signal.SIGINT)
        text, _ = run.communicate(timeout=120)
        print(text.decode(errors="replace")[-1500:])
        print(f"report: {out / 'report.json'} exists: {(out / 'report.json').exists()}")


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    take(Path(args[0] if args else "docs/hmi-live.svg"), realtime="--realtime" in sys.argv)
