"""Stopping a server a test started: politely first, then for sure, so no process outlives its test."""

from __future__ import annotations

import subprocess


def stop(proc: subprocess.Popen, timeout: float = 20.0) -> None:
    """SIGTERM, up to ``timeout`` seconds to exit, then SIGKILL; always reaped."""
    proc.terminate()
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
