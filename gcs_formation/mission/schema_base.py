"""The mission schema's building blocks: constrained number types and the strict base model.

Frames and units as in :mod:`gcs_formation.mission.schema`.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

Vec3 = tuple[float, float, float]
Vec2 = tuple[float, float]
PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
#: A vehicle's id in the mission (references between sections use it). Ids up to 254 are
#: also the MAVLink system id; larger fleets spread over several links give each vehicle a
#: ``system_id`` (unique per link), so state is keyed by (link, system id), never id alone.
SystemId = Annotated[int, Field(ge=1, le=65535, description="Vehicle id in the mission, 1..65535")]
MavSystemId = Annotated[int, Field(ge=1, le=254, description="MAVLink system id, 1..254")]


class StrictModel(BaseModel):
    """Base: frozen, unknown keys rejected, no NaN/inf."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
