"""Refill the generated tables of the docs from the commands that make them.

    python scripts/update_docs.py

A generated block reads ``<!-- NAME table: COMMAND -->`` ... ``<!-- /NAME table -->`` in
README.md, docs/*.md and pretrained/README.md; its content is replaced by COMMAND's output (run
from the repository root; plain text that is not a markdown table goes in a code block). The
commands only read finished results, so this takes seconds.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

from latent_envs._io import atomic_write

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(
    r"(<!-- (?P<name>[\w-]+) table: (?P<command>.+?) -->\n)(?P<body>.*?)(<!-- /(?P=name) table -->)", re.S
)


def render(command: str) -> str:
    argv = shlex.split(command)
    if argv[0] == "python":
        argv[0] = sys.executable
    run = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    if run.returncode:
        sys.exit(f"{command} failed:\n{run.stderr}")
    out = run.stdout.strip()
    if out.startswith("|") and len(out.splitlines()) <= 2:
        sys.exit(f"{command} printed a table without rows: are its results there?")
    return out if out.startswith("|") else f"```\n{out}\n```"


def main() -> None:
    outputs: dict[str, str] = {}
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "pretrained" / "README.md"]:
        text = path.read_text()

        def fill(m: re.Match) -> str:
            command = m["command"]
            if command not in outputs:
                outputs[command] = render(command)
            return f"{m[1]}{outputs[command]}\n{m[5]}"

        new = BLOCK.sub(fill, text)
        if new != text:
            atomic_write(path, lambda tmp, new=new: Path(tmp).write_text(new))
            print(f"updated {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
