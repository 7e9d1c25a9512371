"""Child processes of the benchmarks: each in its own process group, always stopped."""
from __future__ import annotations

import os
import signal
import subprocess

import psutil


def stop_group(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """SIGINT the process's group, wait ``timeout`` s, then SIGKILL what is left of the group."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # the process, or children it left behind
    except ProcessLookupError:
        pass
    proc.wait(5)


def tree_cpu_seconds(pid: int) -> float:
    """Return the CPU seconds (user + system) of ``pid`` and its children so far."""
    total = 0.0
    root = psutil.Process(pid)
    for proc in [root, *root.children(recursive=True)]:
        try:
            t = proc.cpu_times()
            total += t.user + t.system
        except psutil.NoSuchProcess:
            pass
    return total
