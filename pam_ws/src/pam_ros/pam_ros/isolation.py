"""
DDS isolation for test sessions and benchmark runs on one machine.

Each claims a ROS_DOMAIN_ID no other holder on this machine has: an flock'ed
file per id under /tmp/pam-ros-domains, held until its handle is closed or the
process ends. With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST beside it, two test
runs, a test run and a benchmark, or either beside a demo never see each other.
"""
from __future__ import annotations

import fcntl
import random
from pathlib import Path

DOMAIN_LOCK_DIR = Path("/tmp/pam-ros-domains")


def claim_domain_id(exclude=()) -> tuple[int, object]:
    """
    Lock a ROS domain id (1..200, none in ``exclude``) that no other holder has.

    Returns ``(id, lock handle)``; the id stays claimed until the handle is
    closed (or the process ends).
    """
    DOMAIN_LOCK_DIR.mkdir(exist_ok=True)
    candidates = [d for d in range(1, 201) if d not in set(exclude)]
    random.shuffle(candidates)
    for domain in candidates:
        handle = open(DOMAIN_LOCK_DIR / f"{domain}.lock", "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            continue
        return domain, handle
    raise RuntimeError("no free ROS_DOMAIN_ID in 1..200")
