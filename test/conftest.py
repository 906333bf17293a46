"""Test-wide set-up: DDS isolation for every test run (unique ROS_DOMAIN_ID, localhost only).

The domain id is drawn at random and claimed with an exclusive lock file, so that concurrent
test runs on one machine never share a domain; subprocesses inherit it through the environment.
"""

from __future__ import annotations

import fcntl
import os
import random
import tempfile
from pathlib import Path

_LOCK_HANDLE = None


def _claim_domain() -> int:
    global _LOCK_HANDLE  # noqa: PLW0603 - the lock must live as long as the test run
    lock_dir = Path(tempfile.gettempdir()) / "flexarm_ros_test_domains"
    lock_dir.mkdir(exist_ok=True)
    candidates = list(range(1, 101))
    random.SystemRandom().shuffle(candidates)
    for domain in candidates:
        handle = (lock_dir / f"{domain}.lock").open("w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _LOCK_HANDLE = handle
        return domain
    return random.SystemRandom().randint(1, 100)


if "FLEXARM_TEST_DOMAIN_FIXED" not in os.environ:
    os.environ["ROS_DOMAIN_ID"] = str(_claim_domain())
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("MPLBACKEND", "Agg")
