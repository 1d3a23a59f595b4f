"""`make lab` keeps Jupyter's token on (a request without it is refused, one with the printed token is served) and
opens quiet (no Jupyter news prompt)."""

import json
import os
import re
import signal
import socket
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def accepts(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=2):
            return True
    except OSError:
        return False


def status(url: str) -> int:
    try:
        with urllib.request.urlopen(url, timeout=10) as response:
            return response.status
    except urllib.error.HTTPError as err:
        return err.code


def test_make_lab_serves_only_with_its_token(tmp_path):
    port = free_port()
    env = {**os.environ, "JUPYTER_RUNTIME_DIR": str(tmp_path / "runtime"), "JUPYTER_CONFIG_DIR": str(tmp_path / "cfg")}
    env.pop("JUPYTER_TOKEN", None)
    log = tmp_path / "lab.log"
    with log.open("w") as out:
        proc = subprocess.Popen(["make", "--no-print-directory", "lab", f"PORT={port}"], cwd=ROOT, env=env,
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        token = None
        deadline = time.monotonic() + 180  # Jupyter starts in ~15 s; a loaded 2-core machine needed over 60
        while time.monotonic() < deadline:  # the URL with the token, as Jupyter prints it
            found = re.search(rf"http://127\.0\.0\.1:{port}/lab\?token=(\w+)", log.read_text())
            if found:
                token = found.group(1)
                break
            assert proc.poll() is None, log.read_text()
            time.sleep(0.25)
        assert token, log.read_text()
        while not accepts(port):  # once, on a loaded machine, the URL was printed before the port took connections
            assert time.monotonic() < deadline and proc.poll() is None, log.read_text()
            time.sleep(0.25)
        api = f"http://127.0.0.1:{port}/api/contents"
        assert status(api) == 403  # no token: refused
        assert status(f"{api}?token=wrong{token}") == 403
        assert status(f"{api}?token={token}") == 200
        notification = f"http://127.0.0.1:{port}/lab/api/settings/@jupyterlab/apputils-extension:notification"
        with urllib.request.urlopen(f"{notification}?token={token}", timeout=10) as response:
            defaults = json.load(response)["schema"]["properties"]  # overrides.json sets the defaults
        assert defaults["fetchNews"]["default"] == "false"  # the page asks about news only when it is 'none'
        assert defaults["checkForUpdates"]["default"] is False
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
