"""
The host's own floor, measured beside every benchmark: an empty 1 kHz loop and the load.

This machine is a shared 2-core VM whose noise comes and goes by the minute: a
figure means something only beside what the host allowed in the same window.
``host_floor()`` runs an empty loop on absolute 1 ms deadlines in a fresh
process (no ROS, no work) and counts the ticks that started more than 0.5 ms
late; ``busiest_processes()`` names what else was running.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import psutil

QUIET_MISS_PERCENT = 2.0   # a window whose empty loop missed more than this is noisy
LATE_TOLERANCE = 0.5e-3    # s: a tick later than this counts as missed

_FLOOR_CODE = """
import json, time
period, tolerance, ticks = 1e-3, {tolerance!r}, {ticks!r}
late = 0
worst = 0.0
start = time.monotonic()
for k in range(1, ticks + 1):
    deadline = start + k * period
    now = time.monotonic()
    if now < deadline:
        time.sleep(deadline - now)
    lateness = time.monotonic() - deadline
    worst = max(worst, lateness)
    late += lateness > tolerance
print(json.dumps({{"ticks": ticks, "misses": late, "max_late_ms": worst * 1e3}}))
"""


def host_floor(seconds: float = 5.0) -> dict:
    """
    Measure the host's floor now.

    Parameters
    ----------
    seconds : float
        How long the empty 1 kHz loop runs, s.

    Returns
    -------
    dict
        ``miss_pct`` (% of ticks more than 0.5 ms late), ``ticks``, ``misses``,
        ``max_late_ms``, ``loadavg`` (1, 5, 15 min) and ``busiest`` (the processes
        using most CPU, as ``ps`` names them).

    """
    code = _FLOOR_CODE.format(tolerance=LATE_TOLERANCE, ticks=int(seconds * 1000))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, timeout=seconds + 60)
    floor = json.loads(done.stdout.strip().splitlines()[-1])
    floor["miss_pct"] = 100.0 * floor["misses"] / floor["ticks"]
    floor["loadavg"] = [round(v, 2) for v in os.getloadavg()]
    floor["busiest"] = busiest_processes()
    return floor


def busiest_processes(count: int = 3, window: float = 0.5) -> list[str]:
    """Name the ``count`` processes that used most CPU over ``window`` s ("12% python x")."""
    procs = []
    for proc in psutil.process_iter(["pid"]):
        try:
            proc.cpu_percent(None)
            procs.append(proc)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    time.sleep(window)
    used = []
    for proc in procs:
        try:
            used.append((proc.cpu_percent(None), " ".join(proc.cmdline())[:80] or proc.name()))
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    used.sort(reverse=True)
    return [f"{cpu:.0f}% {name}" for cpu, name in used[:count] if cpu > 0.0]


def floor_text(before: dict, after: dict) -> str:
    """Summarise both floors of a window in words, for a row's notes."""
    return (f"host floor: empty 1 kHz loop missed {before['miss_pct']:.2f} % before and "
            f"{after['miss_pct']:.2f} % after (max late "
            f"{max(before['max_late_ms'], after['max_late_ms']):.1f} ms), load {before['loadavg'][0]:.2f} -> {after['loadavg'][0]:.2f}")


if __name__ == "__main__":
    print(json.dumps(host_floor(float(sys.argv[1]) if len(sys.argv) > 1 else 5.0), indent=2))
