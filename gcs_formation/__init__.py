"""gcs-formation: MAVLink formation orchestrator.

Inside the package every position is NED in metres relative to one shared origin and
every velocity is NED in m/s; angles are radians unless a name says ``_deg``.
"""

__version__ = "0.1.0"
