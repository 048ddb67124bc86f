"""Refresh the ``--help`` blocks of docs/reference.md from the commands themselves.

Run ``.venv/bin/python docs/update_reference.py`` after changing a command-line interface; the
prose around each block is kept. tests/test_docker.py fails when the page is stale.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

PAGE = Path(__file__).resolve().parent / "reference.md"
BIN = Path(sys.executable).parent


def help_text(command: str) -> str:
    exe, *rest = command.split()
    env = dict(os.environ, COLUMNS="80", MAVLINK20="1")
    r = subprocess.run([str(BIN / exe), *rest, "--help"], capture_output=True, text=True,
                       env=env, timeout=120)
    return r.stdout.rstrip()


def main() -> None:
    text = PAGE.read_text()
    out = []
    pos = 0
    for m in re.finditer(r"^(##+) (hil-[a-z]+(?: [a-z]+)?)\n", text, flags=re.M):
        block = re.compile(r"```\n.*?\n```", re.S).search(text, m.end())
        nxt = re.compile(r"^##+ ", re.M).search(text, m.end())
        if block is None or (nxt is not None and block.start() > nxt.start()):
            continue
        out.append(text[pos:block.start()])
        out.append("```\n" + help_text(m.group(2)) + "\n```")
        pos = block.end()
    out.append(text[pos:])
    PAGE.write_text("".join(out))
    print(f"refreshed {PAGE}")


if __name__ == "__main__":
    main()
