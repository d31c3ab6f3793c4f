"""The demo's world and drive: a compact town whose revisits come soon after the recent window."""

from __future__ import annotations

from .lidar import Lidar
from .trajectory import DriveParams
from .world import WorldParams

# A compact town: laps around its blocks take 25-35 s, so revisits come soon after the
# detector's 20 s window of recent frames. The camera runs at 5 Hz, as many place-recognition
# datasets do, which keeps the demo to a few hundred frames.
DEMO_WORLD = WorldParams(blocks_x=3, blocks_y=3, block_min=30.0, block_max=45.0)
DEMO_DRIVE = DriveParams(fps=5.0, repeat_probability=0.6, transfer_probability=0.2)
# The HDL-64 pattern at half the usual columns (0.7 degrees apart): the demo's odometry keeps the
# errors of a skewed 5 Hz scan and costs half as much.
DEMO_LIDAR = Lidar(azimuths=512)
DEMO_FRAMES = 400
DEMO_SEED = 2
