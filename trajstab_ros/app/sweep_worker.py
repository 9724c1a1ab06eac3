"""The Dask worker plugin of ``trajstab sweep`` / ``tune`` with ``--engine ros`` (its own
module: importing it imports ``distributed``, which ``trajstab --help`` need not load)."""
from __future__ import annotations

import os
import zlib

from distributed import WorkerPlugin

from trajstab_ros.app.processes import DOMAIN_ID, keep_discovery_local


class RosDomainPlugin(WorkerPlugin):
    """Each worker process gets a ROS domain of its own, ``first + i mod count`` (i = the
    worker's name in a LocalCluster, 0..N-1; else a hash of its address), and localhost
    discovery, before any run starts rclpy there (``engines.run_ros`` takes
    $ROS_DOMAIN_ID)."""

    name = "trajstab-ros-domain"

    def __init__(self, first: int, count: int) -> None:
        self.first, self.count = first, count

    def setup(self, worker) -> None:
        index = worker.name if isinstance(worker.name, int) else \
            zlib.crc32(str(worker.address).encode())
        keep_discovery_local()
        os.environ[DOMAIN_ID] = str(self.first + index % self.count)
