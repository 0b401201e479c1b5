"""Maps from radar point clouds: the 2-D log-odds occupancy grid of a pass (`uavsar.mapping.occupancy`)."""

from uavsar.mapping.occupancy import (
    MapGeometry,
    MappingError,
    MapScore,
    OccupancyConfig,
    OccupancyGrid,
    boresight_heading_rad,
    radar_frame_to_world,
    score_map,
)

__all__ = [
    "MapGeometry",
    "MapScore",
    "MappingError",
    "OccupancyConfig",
    "OccupancyGrid",
    "boresight_heading_rad",
    "radar_frame_to_world",
    "score_map",
]
