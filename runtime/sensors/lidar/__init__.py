"""A 2D lidar as an obstacle source: the Slamtec RPLidar protocol, its serial driver and the scan's points."""

from runtime.sensors.lidar.rplidar import RPLidar
from runtime.sensors.lidar.scan import LidarError, LidarScan, LidarStale, LidarTimeout

__all__ = ["LidarError", "LidarScan", "LidarStale", "LidarTimeout", "RPLidar"]
