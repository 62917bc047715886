"""Safety layer over every law's output: geofence, speed and acceleration limits, pairwise
separation (pure math, no clock, no I/O).

- :mod:`~gcs_formation.safety.shaper`: :class:`SetpointShaper`, the one call per law sample
  that ``simulate`` and ``fly`` both make, and the order the parts apply in;
- :mod:`~gcs_formation.safety.shield`: the braking-backup separation shield (why this
  design, what it guarantees and what it does not);
- :mod:`~gcs_formation.safety.backup`: the braking manoeuvre in closed form, which the
  shield certifies;
- :mod:`~gcs_formation.safety.fence`: cylinder and convex-polygon geofences.
"""

from gcs_formation.safety.backup import shield_lag_s
from gcs_formation.safety.fence import CylinderFence, PolygonFence, fence_from_config
from gcs_formation.safety.shaper import SetpointShaper
from gcs_formation.safety.shield import SeparationShield, ShieldResult

__all__ = [
    "CylinderFence",
    "PolygonFence",
    "SeparationShield",
    "SetpointShaper",
    "ShieldResult",
    "fence_from_config",
    "shield_lag_s",
]
