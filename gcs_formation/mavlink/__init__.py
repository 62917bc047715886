"""MAVLink layers: :mod:`messages` (pure translation), :mod:`codec` (pymavlink encode and
decode, one object per peer) and :mod:`link` (transports). Only this package imports
pymavlink inside gcs_formation.
"""

from gcs_formation.mavlink.codec import CodecStats, MavCodec, dialect, fast_crc_active, message_class

__all__ = ["CodecStats", "MavCodec", "dialect", "fast_crc_active", "message_class"]
