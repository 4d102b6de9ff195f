"""Every command of the README's "See it in the browser" section runs: the recording is made, and
the page commands serve a page a real browser connects to (on a free port instead of the one the
README names, so a busy port cannot fail the test), ending with exit 130 on Ctrl-C."""
from __future__ import annotations

import re
import shlex
import signal
import subprocess
import sys
from pathlib import Path

from .conftest import canvas_image, not_blank, open_page

ROOT = Path(__file__).resolve().parents[2]
GIMBAL = str(Path(sys.executable).with_name("gimbal"))


def _commands():
    text = (ROOT / "README.md").read_text()
    section = text.split("## See it in the browser", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    return [shlex.split(line) for line in block.splitlines() if line.strip()]


def test_the_browser_section_commands_run(browser):
    commands = _commands()
    assert any("--web" in c for c in commands) and any("--record" in c for c in commands)
    for argv in commands:
        assert argv[0] == ".venv/bin/gimbal"
        argv = [GIMBAL] + argv[1:]
        if "--web" not in argv:
            out = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300)
            assert out.returncode == 0, f"{shlex.join(argv)}: {out.stderr}"
            continue
        argv[argv.index("--web") + 1] = "0"
        if "--listen" in argv:
            argv[argv.index("--listen") + 1] = "127.0.0.1:0"
        proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line = proc.stdout.readline()         # the page's address comes first
            url = re.search(r"http://127\.0\.0\.1:\d+/", line)
            assert url, f"{shlex.join(argv)} printed {line!r}: {proc.stderr.read() if proc.poll() is not None else ''}"
            page = open_page(browser, url.group(0))
            try:
                assert not_blank(canvas_image(page))
            finally:
                page.close()
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=60) == 130
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
