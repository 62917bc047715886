"""Formation laws (pure numpy): pigeon_apf, des_follower, backstepping."""

from __future__ import annotations

from gcs_formation.laws.base import FormationLaw, LawInput, LawOutput, LeaderSample, Recording
from gcs_formation.mission.schema import Mission

__all__ = ["FormationLaw", "LawInput", "LawOutput", "LeaderSample", "Recording", "build_law"]


def build_law(mission: Mission) -> FormationLaw:
    """The mission's law, ready to step."""
    law = mission.formation.law
    if law == "pigeon_apf":
        from gcs_formation.laws.pigeon_apf import PigeonApfLaw

        return PigeonApfLaw.from_mission(mission)
    if law == "des_follower":
        from gcs_formation.laws.des_follower import DesFollowerLaw

        return DesFollowerLaw.from_mission(mission)
    if law == "backstepping":
        from gcs_formation.laws.backstepping import BacksteppingLaw

        return BacksteppingLaw.from_mission(mission)
    raise ValueError(f"unknown law {law!r}")
