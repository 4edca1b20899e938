"""Test helpers for servers run as subprocesses: a free loopback port, and a CLI server that is up while a
`with` block runs (`maskcontrol app`, `maskcontrol serve`)."""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest


def free_port() -> int:
    """A loopback port nothing listens on (free when asked; nothing holds it afterwards)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@contextlib.contextmanager
def running_cli_server(
    arguments: list[str],
    ready_url: str,
    log: Path,
    *,
    env: Mapping[str, str],
    cwd: Path,
    timeout_s: float,
    poll_s: float = 0.25,
) -> Iterator[None]:
    """Run `python -m maskcontrol.apps.cli ARGUMENTS` (output to `log`) until the block ends; enter the block
    once `ready_url` answers 200. Fails the test, with the log's tail, if the server exits or stays silent for
    `timeout_s`."""
    command = f"maskcontrol {arguments[0]}"
    with log.open("w") as out:
        process = subprocess.Popen(
            [sys.executable, "-m", "maskcontrol.apps.cli", *arguments],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=dict(env),
            cwd=cwd,
        )
        try:
            deadline = time.monotonic() + timeout_s
            while True:
                if process.poll() is not None:
                    pytest.fail(f"{command} exited with {process.returncode}:\n{log.read_text()[-3000:]}")
                try:
                    with urllib.request.urlopen(ready_url, timeout=5) as response:
                        if response.status == 200:
                            break
                except OSError:
                    pass
                if time.monotonic() > deadline:
                    pytest.fail(f"{command} did not answer within {timeout_s} s:\n{log.read_text()[-3000:]}")
                time.sleep(poll_s)
            yield
        finally:
            process.terminate()
            try:
                process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(5)
